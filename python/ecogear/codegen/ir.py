"""ONNX graph -> a small IR of dense layers, checked to be a supported MLP, then specialised
for the controller: the one-hot gear input folded into per-gear layer-1 biases, weights put
in the blocked layout the C kernels read (ecogear_kernels.h), the output layer kept row-major."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnx
from onnx import numpy_helper

from ..errors import EcogearError

SUPPORTED = {"Gemm", "MatMul", "Add", "Tanh", "Relu", "Reshape", "Mul", "Softmax"}


@dataclass(frozen=True)
class Dense:
    weight: np.ndarray  # (out, in) float32, nn.Linear layout
    bias: np.ndarray  # (out,)
    activation: str  # none | tanh | relu


@dataclass(frozen=True)
class GraphIR:
    layers: list[Dense]
    horizon: int
    num_gears: int
    softargmax_k: float
    num_inputs: int


def read_graph(model: onnx.ModelProto, where: str) -> GraphIR:
    g = model.graph
    inits = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    consts = {}
    for node in g.node:
        if node.op_type == "Constant":
            consts[node.output[0]] = numpy_helper.to_array(node.attribute[0].t)
    inits.update(consts)
    layers: list[Dense] = []
    pending: tuple[np.ndarray, np.ndarray | None] | None = None
    shape = None
    k = 1.0
    saw_softmax = False
    if len(g.input) != 1:
        raise EcogearError(f"{where}: expected one graph input, got {len(g.input)}")
    dims = g.input[0].type.tensor_type.shape.dim
    num_inputs = int(dims[-1].dim_value)

    def flush() -> None:
        nonlocal pending
        if pending is not None:
            w, b = pending
            layers.append(Dense(w, np.zeros(w.shape[0], np.float32) if b is None else b,
                                "none"))
            pending = None

    for node in g.node:
        op = node.op_type
        if op == "Constant":
            continue
        if op not in SUPPORTED:
            raise EcogearError(f"{where}: unsupported ONNX op {op} (node {node.name or '?'}); "
                               f"supported: {', '.join(sorted(SUPPORTED))}")
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        if op == "Gemm":
            flush()
            w = inits[node.input[1]].astype(np.float32)
            if attrs.get("transA", 0) or attrs.get("alpha", 1.0) != 1.0 or \
                    attrs.get("beta", 1.0) != 1.0:
                raise EcogearError(f"{where}: Gemm {node.name}: only alpha=beta=1, transA=0")
            w = w if attrs.get("transB", 0) else w.T
            b = inits[node.input[2]].astype(np.float32).reshape(-1) if len(node.input) > 2 \
                else None
            pending = (np.ascontiguousarray(w), b)
        elif op == "MatMul":
            flush()
            pending = (np.ascontiguousarray(inits[node.input[1]].astype(np.float32).T), None)
        elif op == "Add":
            if pending is None or pending[1] is not None:
                raise EcogearError(f"{where}: Add {node.name} does not follow a MatMul")
            b = next(inits[i] for i in node.input if i in inits)
            pending = (pending[0], b.astype(np.float32).reshape(-1))
        elif op in ("Tanh", "Relu"):
            if pending is None:
                raise EcogearError(f"{where}: {op} {node.name} does not follow a dense layer")
            w, b = pending
            pending = None
            layers.append(Dense(w, np.zeros(w.shape[0], np.float32) if b is None else b,
                                op.lower()))
        elif op == "Reshape":
            flush()
            shape = [int(s) for s in inits[node.input[1]]]
        elif op == "Mul":
            k = float(next(inits[i] for i in node.input if i in inits).reshape(-1)[0])
        elif op == "Softmax":
            saw_softmax = True
    flush()
    if shape is None or len(shape) != 3 or not saw_softmax:
        raise EcogearError(f"{where}: expected Reshape to (batch, N, G) and Softmax at the end")
    if not layers or layers[-1].activation != "none":
        raise EcogearError(f"{where}: the last dense layer must have no activation")
    horizon, gears = shape[1], shape[2]
    if layers[-1].weight.shape[0] != horizon * gears:
        raise EcogearError(f"{where}: output size {layers[-1].weight.shape[0]} != N*G")
    if k <= 0:
        raise EcogearError(f"{where}: soft-argmax factor K must be > 0, got {k}")
    for a, b in zip(layers, layers[1:], strict=False):
        if a.weight.shape[0] != b.weight.shape[1]:
            raise EcogearError(f"{where}: layer sizes do not chain")
    return GraphIR(layers, horizon, gears, k, num_inputs)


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
