"""ONNX export of the trained network, written with onnx.helper so the graph is exactly the
MLP the code generator expects: Gemm+Tanh per hidden layer, Gemm, Reshape, Mul(K), Softmax;
with continuous outputs per step, a Split after the Reshape sends the pair's logits to
Mul(K), Softmax and the continuous values to the graph output u.
The input normalisation is folded into the first Gemm (W' = W/std, b' = b - W' mean), so
the graph takes raw physical inputs. Opset pinned, no local functions."""

from __future__ import annotations

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper, numpy_helper

from .model import GearNet

OPSET = 17


def folded_layers(net: GearNet) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W, b) per Linear layer in float32, nn.Linear layout W: (out, in), normalisation folded
    into layer 1 (computed in float64, rounded once)."""
    out = []
    with torch.no_grad():
        for i, lin in enumerate(net.linear_layers()):
            w = lin.weight.double().numpy()
            b = lin.bias.double().numpy()
            if i == 0:
                std = net.in_std.double().numpy()
                mean = net.in_mean.double().numpy()
                w = w / std
                b = b - w @ mean
            out.append((w.astype(np.float32), b.astype(np.float32)))
    return out


def to_onnx(net: GearNet) -> onnx.ModelProto:
    spec = net.spec
    layers = folded_layers(net)
    nodes, inits = [], []
    x = "x"
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        inits += [numpy_helper.from_array(w, f"W{i}"), numpy_helper.from_array(b, f"B{i}")]
        y = "z" if i == last else f"a{i}"
        nodes.append(helper.make_node("Gemm", [x, f"W{i}", f"B{i}"], [y], transB=1,
                                      name=f"gemm{i}"))
        if i < last:
            nodes.append(helper.make_node("Tanh", [y], [f"h{i}"], name=f"tanh{i}"))
            y = f"h{i}"
        x = y
    n, g, c = spec.horizon, spec.num_gears, spec.continuous
    inits.append(numpy_helper.from_array(
        np.array([-1, n, g + c], dtype=np.int64), "pair_shape"))
    inits.append(numpy_helper.from_array(np.array(spec.softargmax_k, dtype=np.float32), "K"))
    if c:  # every step's outputs: the pair's logits, then the continuous values (u)
        inits.append(numpy_helper.from_array(np.array([g, c], dtype=np.int64), "split"))
        nodes += [
            helper.make_node("Reshape", ["z", "pair_shape"], ["steps"], name="pairs"),
            helper.make_node("Split", ["steps", "split"], ["logits", "u"], axis=2,
                             name="heads"),
        ]
    else:
        nodes.append(helper.make_node("Reshape", ["z", "pair_shape"], ["logits"],
                                      name="pairs"))
    nodes += [
        helper.make_node("Mul", ["logits", "K"], ["kz"], name="scale_k"),
        helper.make_node("Softmax", ["kz"], ["b"], axis=-1, name="softargmax"),
    ]
    outputs = [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", n, g]),
               helper.make_tensor_value_info("b", TensorProto.FLOAT, ["batch", n, g])]
    if c:
        outputs.append(helper.make_tensor_value_info("u", TensorProto.FLOAT, ["batch", n, c]))
    graph = helper.make_graph(
        nodes, "ecogear_gearnet",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["batch", spec.num_inputs])],
        outputs, initializer=inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="ecogear")
    model.ir_version = 8
    onnx.checker.check_model(model, full_check=True)
    return model
