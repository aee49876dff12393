"""ONNX graph -> a small IR of dense layers, then specialised for the controller: the one-hot
gear input folded into per-gear layer-1 biases, weights put in the blocked layout the C
kernels read (ecogear_kernels.h), the output layer kept row-major.

The reader resolves the graph by tensor names, as onnx2c does: it follows the one tensor from
the graph input to the outputs and accepts exactly the chain the exporter writes,

    x -> Gemm -> Tanh -> ... -> Gemm -> Reshape(-1, N, G) = logits -> Mul(K) -> Softmax = b

or, with C continuous outputs per step (the eco-drive problem's end speed),

    ... -> Gemm -> Reshape(-1, N, G + C) -> Split(axis 2: G, C) -> logits -> Mul -> Softmax
                                                                 -> u (a graph output)

Any node off that chain, an op in the wrong place, a Mul that is not a scalar right before
the Softmax, or a Softmax on another axis is refused by name: nothing is skipped or guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx
from onnx import numpy_helper

from ..errors import EcogearError


@dataclass(frozen=True)
class Dense:
    weight: np.ndarray  # (out, in) float32, nn.Linear layout
    bias: np.ndarray  # (out,)
    activation: str  # none | tanh


@dataclass(frozen=True)
class GraphIR:
    layers: list[Dense]
    horizon: int
    num_gears: int
    softargmax_k: float
    num_inputs: int
    continuous: int = 0  # raw continuous outputs per step after each pair (graph output u)


def _node_name(node: onnx.NodeProto) -> str:
    return f"{node.op_type} node {node.name or '(unnamed)'}"


class _Graph:
    """Tensor-name view of a graph: constants, and which node consumes which tensor."""

    def __init__(self, model: onnx.ModelProto, where: str) -> None:
        g = model.graph
        self.where = where
        self.consts = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        self.nodes = []
        for node in g.node:
            if node.op_type == "Constant":
                if len(node.attribute) != 1 or node.attribute[0].name != "value":
                    raise EcogearError(f"{where}: {_node_name(node)}: only tensor constants")
                self.consts[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
            else:
                self.nodes.append(node)
        self.consumers: dict[str, list[onnx.NodeProto]] = {}
        for node in self.nodes:
            for name in node.input:
                if name not in self.consts:
                    self.consumers.setdefault(name, []).append(node)
        self.visited: set[int] = set()

    def fail(self, msg: str) -> None:
        raise EcogearError(f"{self.where}: {msg}")

    def next_node(self, tensor: str, allow_end: bool = False) -> onnx.NodeProto | None:
        users = self.consumers.get(tensor, [])
        if not users:
            if allow_end:
                return None
            self.fail(f"tensor {tensor!r} is not consumed: the graph ends before the "
                      "Reshape/Mul/Softmax head")
        if len(users) > 1:
            self.fail(f"tensor {tensor!r} feeds {len(users)} nodes "
                      f"({', '.join(_node_name(n) for n in users)}); only a chain is supported")
        node = users[0]
        self.visited.add(id(node))
        return node

    def const(self, node: onnx.NodeProto, i: int, what: str) -> np.ndarray:
        if len(node.input) <= i or node.input[i] not in self.consts:
            self.fail(f"{_node_name(node)}: {what} must be an initializer or Constant")
        return self.consts[node.input[i]]

    def expect(self, node: onnx.NodeProto | None, ops: tuple[str, ...], after: str) -> None:
        if node is None or node.op_type not in ops:
            got = "the end of the graph" if node is None else _node_name(node)
            self.fail(f"{got} after {after}: expected {' or '.join(ops)} (supported chain: "
                      "Gemm, Tanh, ..., Gemm, Reshape, Mul, Softmax)")


def _attrs(node: onnx.NodeProto) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _gemm(g: _Graph, node: onnx.NodeProto, x: str) -> tuple[np.ndarray, np.ndarray]:
    a = _attrs(node)
    if node.input[0] != x:
        g.fail(f"{_node_name(node)}: its input A must be the previous tensor {x!r}")
    if a.get("transA", 0) or a.get("alpha", 1.0) != 1.0 or a.get("beta", 1.0) != 1.0:
        g.fail(f"{_node_name(node)}: only alpha = beta = 1 and transA = 0")
    w = g.const(node, 1, "B").astype(np.float32)
    if w.ndim != 2:
        g.fail(f"{_node_name(node)}: B must be a matrix, got shape {list(w.shape)}")
    w = w if a.get("transB", 0) else w.T
    if len(node.input) < 3 or not node.input[2]:
        b = np.zeros(w.shape[0], np.float32)
    else:
        b = g.const(node, 2, "C").astype(np.float32)
        if b.size != w.shape[0] or b.ndim > 1 and b.shape[0] != 1:
            g.fail(f"{_node_name(node)}: bias C of shape {list(b.shape)} does not match "
                   f"{w.shape[0]} outputs")
    return np.ascontiguousarray(w), b.reshape(-1)


SUPPORTED = ("Gemm", "Tanh", "Reshape", "Split", "Mul", "Softmax")


def read_graph(model: onnx.ModelProto, where: str) -> GraphIR:
    g = _Graph(model, where)
    for node in g.nodes:
        if node.op_type not in SUPPORTED:
            g.fail(f"unsupported ONNX op {node.op_type} (node {node.name or '(unnamed)'}); "
                   f"supported: {', '.join(SUPPORTED)} (and Constant)")
    if len(model.graph.input) != 1:
        g.fail(f"expected one graph input, got {len(model.graph.input)}")
    dims = model.graph.input[0].type.tensor_type.shape.dim
    num_inputs = int(dims[-1].dim_value)
    x = model.graph.input[0].name
    layers: list[Dense] = []
    node = g.next_node(x)
    g.expect(node, ("Gemm",), "the graph input")
    while node is not None and node.op_type == "Gemm":
        w, b = _gemm(g, node, x)
        x = node.output[0]
        node = g.next_node(x)
        if node is not None and node.op_type == "Tanh":
            layers.append(Dense(w, b, "tanh"))
            x = node.output[0]
            node = g.next_node(x)
            g.expect(node, ("Gemm",), "Tanh")
        else:
            layers.append(Dense(w, b, "none"))
            g.expect(node, ("Reshape",), "the last Gemm")
    assert node is not None
    shape = [int(s) for s in g.const(node, 1, "shape").reshape(-1)]
    if len(shape) != 3 or shape[0] not in (-1, 0) or min(shape[1:]) <= 0:
        g.fail(f"{_node_name(node)}: expected shape (-1, N, G), got {shape}")
    logits = node.output[0]
    continuous, cont_out = 0, None
    mul = g.next_node(logits)
    g.expect(mul, ("Mul", "Split"), "Reshape")
    assert mul is not None
    if mul.op_type == "Split":  # the pair's logits, then the continuous outputs u
        split = mul
        sizes = [int(s) for s in g.const(split, 1, "split").reshape(-1)]
        axis = _attrs(split).get("axis", 0)
        if axis not in (2, -1) or len(sizes) != 2 or len(split.output) != 2 \
                or min(sizes) <= 0 or sum(sizes) != shape[2]:
            g.fail(f"{_node_name(split)}: expected a split of the last axis into the pair's "
                   f"G logits and the continuous outputs, got axis {axis}, sizes {sizes}")
        shape[2], continuous = sizes
        logits, cont_out = split.output
        if g.next_node(cont_out, allow_end=True) is not None:
            g.fail(f"{_node_name(split)}: its second output must be a graph output")
        mul = g.next_node(logits)
        g.expect(mul, ("Mul",), "Split")
    assert mul is not None
    other = [i for i, name in enumerate(mul.input) if name != logits]
    if len(other) != 1:
        g.fail(f"{_node_name(mul)}: must multiply the logits by one constant")
    k_arr = g.const(mul, other[0], "K")
    if k_arr.size != 1:
        g.fail(f"{_node_name(mul)}: K must be a scalar, got shape {list(k_arr.shape)}")
    k = float(k_arr.reshape(-1)[0])
    if not k > 0:
        g.fail(f"{_node_name(mul)}: soft-argmax factor K must be > 0, got {k}")
    soft = g.next_node(mul.output[0])
    g.expect(soft, ("Softmax",), "Mul")
    assert soft is not None
    # Softmax's default axis is -1 from opset 13; before it, 1 (over the flattened N*G)
    opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")),
                default=0)
    axis = _attrs(soft).get("axis", -1 if opset >= 13 else 1)
    if axis not in (-1, 2):
        g.fail(f"{_node_name(soft)}: axis {axis}: only the last axis (the gears) is supported")
    if g.next_node(soft.output[0], allow_end=True) is not None:
        g.fail(f"{_node_name(soft)}: its output must be a graph output, not consumed")
    off = [n for n in g.nodes if id(n) not in g.visited]
    if off:
        g.fail(f"{_node_name(off[0])} is not on the supported chain "
               "(Gemm, Tanh, ..., Gemm, Reshape, Mul, Softmax)")
    outputs = {o.name for o in model.graph.output}
    want = {logits, soft.output[0]} | ({cont_out} if cont_out else set())
    if outputs != want:
        g.fail(f"graph outputs {sorted(outputs)}: expected the logits {logits!r}, "
               f"the Softmax output {soft.output[0]!r}"
               + (f" and the continuous outputs {cont_out!r}" if cont_out else ""))
    horizon, gears = shape[1], shape[2]
    per_step = gears + continuous
    if layers[-1].weight.shape[0] != horizon * per_step:
        what = "N*(G+C)" if continuous else "N*G"
        g.fail(f"output size {layers[-1].weight.shape[0]} != {what} = {horizon * per_step}")
    if layers[0].weight.shape[1] != num_inputs:
        g.fail(f"first Gemm takes {layers[0].weight.shape[1]} inputs, the graph input has "
               f"{num_inputs}")
    for a, b in zip(layers, layers[1:], strict=False):
        if a.weight.shape[0] != b.weight.shape[1]:
            g.fail("layer sizes do not chain")
    return GraphIR(layers, horizon, gears, k, num_inputs, continuous)
PAD = 16  # outputs are padded to this; the kernels' blocks are 32 wide, the last maybe 16
BLOCK = 32


def padded(n: int) -> int:
    return -(-n // PAD) * PAD


def blocked(w: np.ndarray) -> np.ndarray:
    """(out, in) -> the blocked layout of ecogear_kernels.h, out padded to a multiple of 16:
    blocks of 32 outputs (the last 16 wide if need be), each stored input-major."""
    out, n_in = w.shape
    p = np.zeros((padded(out), n_in), np.float32)
    p[:out] = w
    parts = []
    for o in range(0, len(p), BLOCK):
        parts.append(p[o: o + BLOCK].T.reshape(-1))
    return np.concatenate(parts)


def pad(v: np.ndarray) -> np.ndarray:
    out = np.zeros(padded(len(v)), np.float32)
    out[: len(v)] = v
    return out
