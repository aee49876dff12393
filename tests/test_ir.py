"""The ONNX reader follows the graph by tensor names and accepts only the chain the exporter
writes; every other graph is refused by name (hand-built with onnx.helper)."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from ecogear.codegen.ir import read_graph
from ecogear.errors import EcogearError

N, G, IN, H = 8, 2, 18, 16
RNG = np.random.default_rng(0)
W0 = RNG.standard_normal((H, IN)).astype(np.float32) * 0.3
B0 = RNG.standard_normal(H).astype(np.float32)
W1 = RNG.standard_normal((N * G, H)).astype(np.float32) * 0.3
B1 = RNG.standard_normal(N * G).astype(np.float32)


def _model(nodes, extra_inits=(), outputs=("logits", "b"), k=10.0, opset=17):
    inits = [numpy_helper.from_array(W0, "W0"), numpy_helper.from_array(B0, "B0"),
             numpy_helper.from_array(W1, "W1"), numpy_helper.from_array(B1, "B1"),
             numpy_helper.from_array(np.array([-1, N, G], np.int64), "shape"),
             numpy_helper.from_array(np.array(k, np.float32), "K"), *extra_inits]
    outs = [helper.make_tensor_value_info(o, TensorProto.FLOAT, ["batch", N, G]) for o in outputs]
    graph = helper.make_graph(
        nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", IN])],
        outs, initializer=inits)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    return m


def _chain(**swap):
    """The exporter's chain; swap replaces a node by name."""
    nodes = {
        "gemm0": helper.make_node("Gemm", ["x", "W0", "B0"], ["a0"], transB=1, name="gemm0"),
        "tanh0": helper.make_node("Tanh", ["a0"], ["h0"], name="tanh0"),
        "gemm1": helper.make_node("Gemm", ["h0", "W1", "B1"], ["z"], transB=1, name="gemm1"),
        "pairs": helper.make_node("Reshape", ["z", "shape"], ["logits"], name="pairs"),
        "scale_k": helper.make_node("Mul", ["logits", "K"], ["kz"], name="scale_k"),
        "soft": helper.make_node("Softmax", ["kz"], ["b"], axis=-1, name="soft"),
    }
    nodes.update(swap)
    return [n for n in nodes.values() if n is not None]


def _refused(model) -> str:
    with pytest.raises(EcogearError, match=r"^m\.onnx: ") as e:
        read_graph(model, "m.onnx")
    return str(e.value)


def test_exporters_chain_is_read_and_matches_onnx_runtime():
    m = _model(_chain())
    onnx.checker.check_model(m)
    ir = read_graph(m, "m.onnx")
    assert (ir.horizon, ir.num_gears, ir.softargmax_k, ir.num_inputs) == (N, G, 10.0, IN)
    x = RNG.standard_normal((5, IN)).astype(np.float32)
    h = np.tanh(x @ ir.layers[0].weight.T + ir.layers[0].bias)
    z = (h @ ir.layers[1].weight.T + ir.layers[1].bias).reshape(-1, N, G)
    logits, _ = ort.InferenceSession(m.SerializeToString()).run(None, {"x": x})
    assert np.allclose(z, logits, atol=1e-5)
    assert [layer.activation for layer in ir.layers] == ["tanh", "none"]


def test_the_issue_miscompile_graph_is_refused():
    """Gemm -> Mul(2) -> Tanh -> Gemm -> Reshape -> Softmax(axis=0) used to give K = 2 with
    the hidden scaling dropped."""
    two = numpy_helper.from_array(np.array(2.0, np.float32), "two")
    nodes = _chain(
        gemm0=helper.make_node("Gemm", ["x", "W0", "B0"], ["a"], transB=1, name="gemm0"),
        tanh0=helper.make_node("Tanh", ["a2"], ["h0"], name="tanh0"),
        scale_k=None,
        soft=helper.make_node("Softmax", ["logits"], ["b"], axis=0, name="soft"))
    nodes.insert(1, helper.make_node("Mul", ["a", "two"], ["a2"], name="hidden_mul"))
    msg = _refused(_model(nodes, [two]))
    assert "Mul node hidden_mul after the last Gemm: expected Reshape" in msg


def test_softmax_on_another_axis_is_refused():
    msg = _refused(_model(_chain(
        soft=helper.make_node("Softmax", ["kz"], ["b"], axis=1, name="soft"))))
    assert "Softmax node soft: axis 1: only the last axis" in msg


def test_softmax_default_axis_follows_the_opset():
    """Without an axis attribute Softmax is the last axis from opset 13 and axis 1 (over the
    flattened N*G) before it: the first is read, the second refused."""
    bare = helper.make_node("Softmax", ["kz"], ["b"], name="soft")
    assert read_graph(_model(_chain(soft=bare), opset=13), "m.onnx").num_gears == G
    msg = _refused(_model(_chain(soft=bare), opset=11))
    assert "Softmax node soft: axis 1: only the last axis" in msg
    explicit = helper.make_node("Softmax", ["kz"], ["b"], axis=2, name="soft")
    assert read_graph(_model(_chain(soft=explicit), opset=11), "m.onnx").num_gears == G


def test_mul_must_be_a_scalar_before_softmax():
    vec = numpy_helper.from_array(np.full(G, 10.0, np.float32), "Kv")
    msg = _refused(_model(_chain(
        scale_k=helper.make_node("Mul", ["logits", "Kv"], ["kz"], name="scale_k")), [vec]))
    assert "Mul node scale_k: K must be a scalar, got shape [2]" in msg
    msg = _refused(_model(_chain(), k=-1.0))
    assert "K must be > 0" in msg


def test_a_node_off_the_chain_is_refused_by_name():
    nodes = _chain()
    nodes.append(helper.make_node("Tanh", ["z2"], ["dead"], name="orphan"))
    msg = _refused(_model(nodes))
    assert "Tanh node orphan is not on the supported chain" in msg


def test_a_branch_is_refused():
    nodes = _chain()
    nodes.append(helper.make_node("Tanh", ["a0"], ["side"], name="side_branch"))
    msg = _refused(_model(nodes, outputs=("logits", "b", "side")))
    assert "tensor 'a0' feeds 2 nodes" in msg


def test_gemm_must_read_the_previous_tensor():
    msg = _refused(_model(_chain(
        gemm1=helper.make_node("Gemm", ["x", "W1", "B1"], ["z"], transB=1, name="gemm1"))))
    # x now feeds two nodes: the chain is not a chain
    assert "tensor 'x' feeds 2 nodes" in msg


def test_unsupported_ops_and_missing_head_are_refused():
    msg = _refused(_model(_chain(
        tanh0=helper.make_node("Relu", ["a0"], ["h0"], name="tanh0"))))
    assert "unsupported ONNX op Relu (node tanh0)" in msg
    msg = _refused(_model(_chain(scale_k=None, soft=None), outputs=("logits",)))
    assert "the graph ends before the Reshape/Mul/Softmax head" in msg


def test_gemm_attributes_and_shapes_are_checked():
    msg = _refused(_model(_chain(gemm0=helper.make_node(
        "Gemm", ["x", "W0", "B0"], ["a0"], transB=1, alpha=2.0, name="gemm0"))))
    assert "Gemm node gemm0: only alpha = beta = 1 and transA = 0" in msg
    bad = numpy_helper.from_array(np.array([-1, N, G + 1], np.int64), "shape3")
    msg = _refused(_model(_chain(pairs=helper.make_node(
        "Reshape", ["z", "shape3"], ["logits"], name="pairs")), [bad]))
    assert "output size 16 != N*G = 24" in msg
