"""Controllers as the field ships them: an ONNX graph (or any vectorised function) with input and output
maps.

The closed loop reads ``u = post(N(pre(x)))`` with

    pre(x)  = (x - input_offset) * input_scale            (per state)
    post(y) = output_scale * (y - output_offset)          (per control)

:func:`read_onnx_network` reads an ``.onnx`` file into an :class:`OnnxNetwork`, a small numpy interpreter
of the operators that MATLAB's ``exportONNXNetwork``, Keras / tf2onnx and ``torch.onnx.export`` write for
feed-forward controllers: Sub / Add / Mul / Div / Neg (input normalisation), Gemm, MatMul, Conv with a 1x1
kernel (a dense layer over the channels), Relu, LeakyRelu, Tanh, Sigmoid, Softplus, Elu, Clip, Identity,
Flatten, Reshape, Squeeze, Unsqueeze, Transpose, BatchNormalization (inference), Concat, Cast, Shape,
Gather and Constant. It handles what older exports do:

- a batch size fixed to 1: the first axis of the graph's input is the batch, and a Reshape of a batched
  tensor to a shape starting with 1 keeps the batch instead;
- weights listed among the graph's inputs (an input that has an initializer is a weight, not an input);
- inputs shaped (1, 1, n) or (1, n, 1, 1): the states are reshaped to the declared shape.

Reading runs no code from the file: the protobuf is parsed (``onnx.load_model_from_string``, no external
data), checked, and refused if it uses an operator outside the standard domain or a model-local
function; the interpreter computes in float64. Tests check it against onnxruntime to 1e-6.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Controller", "OnnxNetwork", "UnsupportedOnnx", "read_onnx_network", "MAX_ONNX_BYTES"]

MAX_ONNX_BYTES = 256 * 2**20


class UnsupportedOnnx(ValueError):
    """The graph uses something this interpreter does not run (the message names it)."""


def _attrs(node: Any) -> dict[str, Any]:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _gemm(a: dict, x: np.ndarray, w: np.ndarray, c: np.ndarray | None = None) -> np.ndarray:
    x = x.T if a.get("transA", 0) else x
    w = w.T if a.get("transB", 0) else w
    y = a.get("alpha", 1.0) * (x @ w)
    return y if c is None else y + a.get("beta", 1.0) * c


def _conv(a: dict, x: np.ndarray, w: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """A Conv whose kernel is 1 x ... x 1 (no padding, stride 1, one group): a dense layer over the
    channel axis 1 of x (M, C, *spatial) with w (K, C, 1, ...)."""
    if any(k != 1 for k in w.shape[2:]) or a.get("group", 1) != 1 or any(a.get("pads", [0]))\
            or any(s != 1 for s in a.get("strides", [1])):
        raise UnsupportedOnnx(f"Conv with kernel {list(w.shape[2:])}, group {a.get('group', 1)}, pads "
                              f"{a.get('pads')} or strides {a.get('strides')}: only 1x1 convolutions "
                              "(dense layers) are supported")
    y = np.einsum("kc,mc...->mk...", w.reshape(w.shape[0], w.shape[1]), x)
    if b is not None:
        y = y + b.reshape((1, -1) + (1,) * (x.ndim - 2))
    return y


def _batch_norm(a: dict, x, scale, bias, mean, var) -> np.ndarray:
    shape = (1, -1) + (1,) * (x.ndim - 2)
    eps = a.get("epsilon", 1e-5)
    return (x - mean.reshape(shape)) / np.sqrt(var.reshape(shape) + eps) * scale.reshape(shape) \
        + bias.reshape(shape)


def _clip(a: dict, x, lo=None, hi=None) -> np.ndarray:
    lo = a.get("min", -np.inf) if lo is None else lo
    hi = a.get("max", np.inf) if hi is None else hi
    return np.clip(x, lo, hi)


def _axes(a: dict, axes_in) -> list[int]:
    axes = a.get("axes") if axes_in is None else axes_in
    return [] if axes is None else [int(v) for v in np.atleast_1d(axes)]


def _squeeze(a: dict, x, axes=None) -> np.ndarray:
    axes = _axes(a, axes)
    return np.squeeze(x, axis=tuple(axes)) if axes else np.squeeze(x)


def _unsqueeze(a: dict, x, axes=None) -> np.ndarray:
    out = x
    for ax in sorted(v % (x.ndim + len(_axes(a, axes))) for v in _axes(a, axes)):
        out = np.expand_dims(out, ax)
    return out


_ELEMENTWISE: dict[str, Callable[..., np.ndarray]] = {
    "Add": np.add, "Sub": np.subtract, "Mul": np.multiply, "Div": np.divide, "Neg": np.negative,
    "Relu": lambda x: np.maximum(x, 0.0), "Tanh": np.tanh, "Identity": lambda x: x,
    "Sigmoid": lambda x: 0.5 * (1.0 + np.tanh(0.5 * x)), "Softplus": lambda x: np.logaddexp(0.0, x),
    "MatMul": np.matmul, "Exp": np.exp,
}
_WITH_ATTRS: dict[str, Callable[..., np.ndarray]] = {
    "Gemm": _gemm, "Conv": _conv, "BatchNormalization": _batch_norm, "Clip": _clip,
    "Squeeze": _squeeze, "Unsqueeze": _unsqueeze,
    "LeakyRelu": lambda a, x: np.where(x >= 0, x, a.get("alpha", 0.01) * x),
    "Elu": lambda a, x: np.where(x >= 0, x, a.get("alpha", 1.0) * np.expm1(np.minimum(x, 0.0))),
    "Flatten": lambda a, x: x.reshape(int(np.prod(x.shape[: a.get("axis", 1)])), -1),
    "Transpose": lambda a, x: np.transpose(x, a.get("perm")),
    "Concat": lambda a, *xs: np.concatenate(xs, axis=a["axis"]),
    "Cast": lambda a, x: x.astype(np.float64) if np.issubdtype(x.dtype, np.floating) else x,
    "Shape": lambda a, x: np.asarray(x.shape, dtype=np.int64),
    "Gather": lambda a, x, i: np.take(x, i.astype(np.int64), axis=a.get("axis", 0)),
}
SUPPORTED = sorted({*_ELEMENTWISE, *_WITH_ATTRS, "Reshape", "Constant"})


@dataclass
class OnnxNetwork:
    """An ONNX feed-forward graph run by the numpy interpreter of the module docstring.

    ``input_shape``: the declared input shape (its first axis is the batch), ``n_in`` the number of
    inputs per sample, ``n_out`` of outputs; calling it maps (M, n_in) -> (M, n_out) float64.
    """

    nodes: list[Any]
    weights: dict[str, np.ndarray]
    input_name: str
    output_name: str
    input_shape: tuple[int, ...]
    n_in: int
    n_out: int
    source: str = ""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        m = len(x)
        values: dict[str, np.ndarray] = dict(self.weights)
        batched = {self.input_name}
        values[self.input_name] = x.reshape(m, *self.input_shape[1:])
        for node in self.nodes:
            a = _attrs(node)
            args = [values[i] if i else None for i in node.input]
            while args and args[-1] is None:
                args.pop()
            op = node.op_type
            if op == "Constant":
                from onnx import numpy_helper

                out = numpy_helper.to_array(a["value"]).astype(np.float64) if "value" in a \
                    else np.asarray(a.get("value_float", a.get("value_floats")), dtype=np.float64)
            elif op == "Reshape":
                shape = [int(v) for v in args[1]]
                if node.input[0] in batched and shape and shape[0] == 1 and m != 1:
                    shape[0] = m  # a batch fixed to 1 at export
                out = args[0].reshape([args[0].shape[i] if s == 0 else s for i, s in enumerate(shape)])
            elif op in _ELEMENTWISE:
                out = _ELEMENTWISE[op](*args)
            else:
                out = _WITH_ATTRS[op](a, *args)
            if any(i in batched for i in node.input) and op != "Shape":
                batched |= set(node.output)
            values[node.output[0]] = np.asarray(out)
        y = values[self.output_name]
        return y.reshape(m, -1)


def _static(value_info: Any) -> list[int | None]:
    dims = value_info.type.tensor_type.shape.dim
    return [d.dim_value if d.HasField("dim_value") else None for d in dims]


def read_onnx_network(path: str | os.PathLike[str]) -> OnnxNetwork:
    """Read and check ``path`` (see the module docstring); refuses unsupported or code-running graphs."""
    try:
        import onnx
        from onnx import numpy_helper
    except ImportError as err:
        raise ImportError(f"ONNX controllers need the onnx package: pip install -e \".[onnx]\" ({err})"
                          ) from err
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_ONNX_BYTES:
        raise UnsupportedOnnx(f"{path}: {size} bytes is too large for a controller's ONNX graph")
    try:
        model = onnx.load_model_from_string(path.read_bytes())
    except Exception as err:  # noqa: BLE001 - any parse failure is a bad file
        raise UnsupportedOnnx(f"{path}: not an ONNX model ({err})") from None
    graph = model.graph
    if model.functions:
        raise UnsupportedOnnx(f"{path}: model-local functions are not supported")
    for t in graph.initializer:
        if t.data_location == onnx.TensorProto.EXTERNAL:
            raise UnsupportedOnnx(f"{path}: weight {t.name!r} is stored in an external file")
    for node in graph.node:
        if node.domain not in ("", "ai.onnx"):
            raise UnsupportedOnnx(f"{path}: operator {node.op_type!r} of domain {node.domain!r} is not "
                                  "standard")
        if node.op_type not in SUPPORTED:
            raise UnsupportedOnnx(f"{path}: operator {node.op_type!r} is not supported; supported: "
                                  f"{', '.join(SUPPORTED)}")
    weights = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    weights = {k: v.astype(np.float64) if np.issubdtype(v.dtype, np.floating) else v
               for k, v in weights.items()}
    inputs = [i for i in graph.input if i.name not in weights]
    if len(inputs) != 1 or len(graph.output) < 1:
        raise UnsupportedOnnx(f"{path}: a controller has one input (got {[i.name for i in inputs]}) and an "
                              "output")
    shape = _static(inputs[0])
    if len(shape) < 2 or any(d is None for d in shape[1:]):
        raise UnsupportedOnnx(f"{path}: input shape {shape}: expected a batch axis and fixed sizes after it")
    out_shape = _static(graph.output[0])
    n_out = int(np.prod([d for d in out_shape[1:] if d])) if len(out_shape) > 1 else 0
    net = OnnxNetwork(list(graph.node), weights, inputs[0].name, graph.output[0].name,
                      tuple(int(d or 1) for d in shape), int(np.prod(shape[1:])), n_out, str(path))
    probe = net(np.zeros((2, net.n_in)))
    net.n_out = probe.shape[1]
    return net


@dataclass(frozen=True)
class Controller:
    """``u = output_scale * (network((x - input_offset) * input_scale) - output_offset)``.

    ``network``: a vectorised function (M, n) -> (M, m) (an :class:`OnnxNetwork`, a loaded SB3 policy,
    or any numpy function); the maps are arrays broadcast over the states (n,) and controls (m,).
    """

    network: Callable[[np.ndarray], np.ndarray]
    input_offset: np.ndarray | float = 0.0
    input_scale: np.ndarray | float = 1.0
    output_scale: np.ndarray | float = 1.0
    output_offset: np.ndarray | float = 0.0
    source: str = ""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(self.network((x - self.input_offset) * self.input_scale), dtype=np.float64)
        y = y.reshape(len(x), -1)
        return np.asarray(self.output_scale) * (y - np.asarray(self.output_offset))

    def check(self, n: int, m: int, probe: np.ndarray) -> None:
        """Raise ValueError unless the controller maps (k, n) states to (k, m) finite controls."""
        u = self(probe.reshape(-1, n))
        if u.shape != (len(probe.reshape(-1, n)), m):
            raise ValueError(f"controller {self.source or ''} gives {u.shape[1]} outputs per state; the "
                             f"plant has {m} controls")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"controller {self.source or ''} gives non-finite controls")
