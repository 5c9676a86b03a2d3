"""ONNX controllers: ``load_policy("controller.onnx", env_id)`` as a ``StatePolicy``.

The graph maps a batch of observations ``(M, obs_dim)`` (float32, the env's observation of the state,
normalised first when ``vecnormalize`` is given) to actions ``(M, m)``: its first input and its first
output. Reading it runs no code from the file:

- the file is parsed as an ONNX protobuf (``onnx.load_model_from_string``, no external data files) and
  checked (``onnx.checker``); a graph with an operator outside ONNX's standard domain (a custom op, which
  onnxruntime would run from a registered library), a model-local function or tensors stored in other
  files is refused with ``PolicyLoadRefused``;
- the actions come from onnxruntime on the CPU with no custom-op library registered;
- for the verifier's gradient attack (``torch_actions``) a torch twin is built from the graph by
  :class:`TorchTwin`, which knows Gemm, MatMul, Add, Sub, Mul, Div, Neg, Exp, Relu, Tanh, Sigmoid,
  Clip, Identity, Flatten, Reshape, Cast (to float), Shape, Expand, ConstantOfShape and Constant (what
  ``torch.onnx.export`` writes for SB3's MLP actors); it is checked against onnxruntime on random
  observations when loaded, and a graph with other operators (or a twin that disagrees) gives a policy
  without ``torch_actions`` (the attack then uses finite differences).

A graph is evaluated once when loaded (``probe_graph``), before anything relies on it: on a batch of random
observations, under a time limit (``PROBE_SECONDS``: a ``Loop`` with a huge trip count is stopped), after a
static check of the sizes it would allocate from constants (``ConstantOfShape``, ``Expand``, a ``Loop``'s
trip count). Its output must be ``(batch, m)`` for the env's m actions, and each row's action must be the
one the row alone gives (a graph whose output depends on the rest of the batch, e.g. a ReduceMean over
it, is no state policy). Actions that are not finite name the file and the first such state.

A Stable-Baselines3 policy exports as in SB3's documentation, its deterministic actor's output in
[-1, 1] (SAC, TD3: ``policy.actor(obs, deterministic=True)``); load it with ``action_rescale=(-1, 1)``,
which maps that output onto the env's action box as SB3's ``predict`` unscales it. A graph whose output
ends in a ``Tanh`` (or a ``Clip`` to constant bounds) loaded without ``action_rescale`` for an env whose
action box is another range gives an :class:`ActionRangeWarning` that says what to pass: its actions
would be clipped to the box, not mapped onto it (off by up to half the box's width).

A graph exported with a fixed batch size (SB3's documented export: ``torch.onnx.export`` of one dummy
observation without ``dynamic_axes``) is run with the batch size freed when that graph gives, row for row,
the fixed one's actions on the probe observations (an MLP does), else in batches of its fixed size (row by
row for 1: correct, slower).

onnx and onnxruntime are the optional extra ``pip install -e ".[onnx]"``.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from training.policy_io import ActionRescale, PolicyLoadRefused, observations, torch_observations
from training.vecnormalize import ObsNormalization

log = logging.getLogger(__name__)

MAX_ONNX_BYTES = 256 * 2**20  # a controller's graph is kB to MB
STANDARD_DOMAINS = ("", "ai.onnx")
TWIN_TOLERANCE = 1e-5  # largest |twin - onnxruntime| on the check batch for the twin to be used
TWIN_CHECK_STATES = 256
PROBE_SECONDS = 10.0  # one evaluation of a controller on PROBE_STATES observations takes milliseconds
PROBE_STATES = 64
MAX_CONSTANT_BYTES = 256 * 2**20  # what a constant-shaped tensor of the graph may allocate
MAX_LOOP_TRIPS = 10**6


def _require_onnx() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError as err:
        raise ImportError(f"ONNX controllers need onnx and onnxruntime: pip install -e \".[onnx]\" ({err})"
                          ) from err
    return onnx, onnxruntime


def _nodes(graph: Any) -> list[Any]:
    """Every node of ``graph``, those of subgraphs (If, Loop, Scan bodies) included."""
    out = []
    for node in graph.node:
        out.append(node)
        for attr in node.attribute:
            if attr.type == attr.GRAPH:
                out += _nodes(attr.g)
            elif attr.type == attr.GRAPHS:
                for g in attr.graphs:
                    out += _nodes(g)
    return out


def read_onnx(path: str | os.PathLike[str]) -> Any:
    """The checked ``onnx.ModelProto`` of ``path``; refuses what would run code (see the module docstring)."""
    onnx, _ = _require_onnx()
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_ONNX_BYTES:
        raise ValueError(f"{path}: {size} bytes is too large for a controller's ONNX graph")
    try:
        model = onnx.load_model_from_string(path.read_bytes())
    except Exception as err:  # protobuf's decode errors
        raise ValueError(f"{path}: not an ONNX model ({type(err).__name__}: {err})") from err
    custom = sorted({f"{n.domain}::{n.op_type}" for n in _nodes(model.graph)
                     if n.domain not in STANDARD_DOMAINS})
    custom += sorted({o.domain for o in model.opset_import if o.domain not in STANDARD_DOMAINS})
    if custom:
        raise PolicyLoadRefused(
            f"{path}: the graph uses operators outside ONNX's standard domain ({', '.join(custom)}): custom "
            "operators run code from a library, so SafeNav does not run them; export the controller with "
            "standard operators only")
    if len(model.functions):
        raise PolicyLoadRefused(f"{path}: the model defines local functions "
                                f"({', '.join(f.name for f in model.functions)}); export it without them")
    tensors = list(model.graph.initializer) + [a.t for n in _nodes(model.graph) for a in n.attribute
                                               if a.type == a.TENSOR]
    if any(t.data_location == onnx.TensorProto.EXTERNAL for t in tensors):
        raise PolicyLoadRefused(f"{path}: the graph keeps tensors in external files; save it as one file "
                                "(onnx.save(model, path, save_as_external_data=False))")
    try:
        onnx.checker.check_model(model)
    except Exception as err:  # onnx.checker.ValidationError and friends
        raise ValueError(f"{path}: not a valid ONNX model ({type(err).__name__}: {err})") from err
    return model


# --------------------------------------------------------------------------------------- torch twin
class TwinUnsupported(ValueError):
    """The graph has an operator (or a use of one) that :class:`TorchTwin` does not implement."""


def _attrs(node: Any) -> dict[str, Any]:
    import onnx

    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _gemm(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    alpha, beta = float(a.get("alpha", 1.0)), float(a.get("beta", 1.0))
    trans_a, trans_b = int(a.get("transA", 0)), int(a.get("transB", 0))

    def gemm(x: torch.Tensor, w: torch.Tensor, c: torch.Tensor | None = None) -> torch.Tensor:
        y = (x.T if trans_a else x) @ (w.T if trans_b else w)
        y = alpha * y if alpha != 1.0 else y
        if c is not None:
            y = y + (beta * c if beta != 1.0 else c)
        return y

    return gemm


def _flatten(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    axis = int(a.get("axis", 1))

    def flatten(x: torch.Tensor) -> torch.Tensor:
        k = axis if axis >= 0 else x.ndim + axis
        lead = int(np.prod(x.shape[:k])) if k else 1
        return x.reshape(lead, -1)

    return flatten


def _clip(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    def clip(x: torch.Tensor, lo: torch.Tensor | None = None, hi: torch.Tensor | None = None) -> torch.Tensor:
        if lo is not None:
            x = torch.maximum(x, lo)
        if hi is not None:
            x = torch.minimum(x, hi)
        return x

    return clip


def _reshape(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    if int(a.get("allowzero", 0)):
        raise TwinUnsupported("Reshape with allowzero")

    def reshape(x: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
        dims = [int(d) for d in shape.tolist()]
        dims = [x.shape[i] if d == 0 else d for i, d in enumerate(dims)]
        return x.reshape(dims)

    return reshape


def _cast(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    import onnx

    to = int(a["to"])
    if to not in (onnx.TensorProto.FLOAT, onnx.TensorProto.DOUBLE):
        raise TwinUnsupported(f"Cast to {onnx.TensorProto.DataType.Name(to)}")
    dtype = torch.float32 if to == onnx.TensorProto.FLOAT else torch.float64
    return lambda x: x.to(dtype)


def _constant_of_shape(a: dict[str, Any]) -> Callable[..., torch.Tensor]:
    from onnx import numpy_helper

    value = torch.as_tensor(np.array(numpy_helper.to_array(a["value"]))).reshape(()) if "value" in a \
        else torch.zeros((), dtype=torch.float32)
    return lambda shape: torch.full([int(d) for d in shape.tolist()], value.item(), dtype=value.dtype)


def _expand(x: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:
    return torch.broadcast_to(x, torch.broadcast_shapes(x.shape, tuple(int(d) for d in shape.tolist())))


_SIMPLE: dict[str, Callable[..., torch.Tensor]] = {
    "Shape": lambda x: torch.tensor(x.shape, dtype=torch.int64),
    "Expand": _expand,
    "Exp": torch.exp,
    "MatMul": torch.matmul,
    "Add": torch.add,
    "Sub": torch.sub,
    "Mul": torch.mul,
    "Div": torch.div,
    "Neg": torch.neg,
    "Relu": torch.relu,
    "Tanh": torch.tanh,
    "Sigmoid": torch.sigmoid,
    "Identity": lambda x: x,
}
_WITH_ATTRS: dict[str, Callable[[dict[str, Any]], Callable[..., torch.Tensor]]] = {
    "Gemm": _gemm, "Flatten": _flatten, "Clip": _clip, "Reshape": _reshape, "Cast": _cast,
    "ConstantOfShape": _constant_of_shape,
}


class TorchTwin(torch.nn.Module):
    """The ONNX graph as torch operations (see the module docstring): differentiable in its input."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        from onnx import numpy_helper

        graph = model.graph
        self.constants: dict[str, torch.Tensor] = {}
        for t in graph.initializer:
            self.constants[t.name] = torch.as_tensor(np.array(numpy_helper.to_array(t)))
        inputs = [i.name for i in graph.input if i.name not in self.constants]
        if len(inputs) != 1:
            raise TwinUnsupported(f"{len(inputs)} graph inputs (one observation input expected)")
        self.input = inputs[0]
        self.output = graph.output[0].name
        self.steps: list[tuple[Callable[..., torch.Tensor], list[str], list[str]]] = []
        for node in graph.node:
            attrs = _attrs(node)
            if node.op_type == "Constant":
                if "value" not in attrs:
                    raise TwinUnsupported("Constant without a tensor value")
                value = np.array(numpy_helper.to_array(attrs["value"]))
                self.constants[node.output[0]] = torch.as_tensor(value)
                continue
            if node.op_type in _SIMPLE:
                if attrs:
                    raise TwinUnsupported(f"{node.op_type} with attributes {sorted(attrs)}")
                fn = _SIMPLE[node.op_type]
            elif node.op_type in _WITH_ATTRS:
                fn = _WITH_ATTRS[node.op_type](attrs)
            else:
                raise TwinUnsupported(f"operator {node.op_type}")
            if len(node.output) != 1:
                raise TwinUnsupported(f"{node.op_type} with {len(node.output)} outputs")
            self.steps.append((fn, list(node.input), list(node.output)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        values: dict[str, torch.Tensor] = {**self.constants, self.input: obs}
        for fn, ins, outs in self.steps:
            args = [values[n] if n else None for n in ins]
            while args and args[-1] is None:
                args.pop()
            values[outs[0]] = fn(*args)
        return values[self.output]


# --------------------------------------------------------------------------------------- output range
class ActionRangeWarning(UserWarning):
    """An ONNX controller's output is squashed into a range (a final Tanh or Clip) other than the env's
    action box and no ``action_rescale`` was given: its actions are probably normalised (SB3's SAC / TD3
    export) and would be clipped to the box instead of mapped onto it."""


_PASS_THROUGH = ("Identity", "Reshape", "Flatten", "Squeeze", "Unsqueeze", "Cast")


def output_range(model: Any) -> tuple[str, float, float] | None:
    """The range the graph's last operator squashes its output into: ``("Tanh", -1, 1)``, or ``("Clip",
    lo, hi)`` for a Clip to constant, finite bounds (through Identity, Reshape, Flatten, Squeeze,
    Unsqueeze and Cast after it); None when the graph does not say."""
    graph = model.graph
    producers = {out: node for node in graph.node for out in node.output}
    consts = _constants(graph)
    name = graph.output[0].name
    for _ in range(len(graph.node)):
        node = producers.get(name)
        if node is None:
            return None
        if node.op_type in _PASS_THROUGH and node.input:
            name = node.input[0]
            continue
        if node.op_type == "Tanh":
            return "Tanh", -1.0, 1.0
        if node.op_type == "Clip":
            attrs = _attrs(node)  # opset < 11: min and max attributes; later: inputs 1 and 2
            bounds = [attrs.get("min"), attrs.get("max")]
            for i in (1, 2):
                if len(node.input) > i and node.input[i]:
                    value = consts.get(node.input[i])
                    bounds[i - 1] = None if value is None or value.size != 1 else float(value.reshape(-1)[0])
            lo, hi = bounds
            if lo is not None and hi is not None and np.isfinite(lo) and np.isfinite(hi) and lo < hi:
                return "Clip", float(lo), float(hi)
        return None
    return None


def check_action_range(model: Any, path: Path, env_id: str, box: spaces.Box) -> None:
    """:class:`ActionRangeWarning` when the graph's output range (:func:`output_range`) is not the env's
    action box ``box`` and clipping an output in that range to the box differs from mapping it onto the
    box (what ``action_rescale`` does)."""
    found = output_range(model)
    if found is None or not (np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))):
        return
    op, lo, hi = found
    a = np.linspace(lo, hi, 201)[:, None]
    low, high = box.low.astype(np.float64), box.high.astype(np.float64)
    mapped = low + (a - lo) / (hi - lo) * (high - low)
    gap = float(np.max(np.abs(np.clip(a, low, high) - mapped)))
    if gap <= 1e-6 * (1.0 + float(np.max(np.abs(high - low)))):
        return
    text = f"{lo:g}, {hi:g}"
    warnings.warn(
        f"{path}: the graph's output ends in {op}, so its actions lie in [{text}], but {env_id}'s action box "
        f"is low={low.tolist()}, high={high.tolist()}: a controller with normalised actions (an SB3 SAC or "
        f"TD3 actor exported as SB3's documentation does) needs action_rescale=({text}) (safe-nav verify "
        f"--action-rescale {text.replace(' ', '')}), else its actions are clipped to the box instead of "
        f"mapped onto it (off by up to {gap:.3g}). If its outputs already are the env's actions, pass "
        f"action_rescale=({low.tolist()}, {high.tolist()}) (the identity map) to say so",
        ActionRangeWarning, stacklevel=4)


# --------------------------------------------------------------------------------------- the policy
class OnnxStatePolicy:
    """A ``StatePolicy`` of an ONNX graph run by onnxruntime (see the module docstring).

    ``geometry``: the env's ``NavGeometry`` (states -> observations; None: the observation is the state);
    ``obs_normalization``: VecNormalize statistics; ``action_rescale``: the map of the graph's actions
    onto the env's; ``action_space``: the env's (None: unknown, the graph's output is returned as is).
    """

    def __init__(self, session: Any, obs_shape: tuple[int, ...], action_dim: int, *, path: Path,
                 geometry: Any = None, env_id: str | None = None,
                 obs_normalization: ObsNormalization | None = None,
                 action_rescale: ActionRescale | None = None, action_space: spaces.Box | None = None,
                 chunk: int = 65536, fixed_batch: int | None = None) -> None:
        self.session = session
        self.path = path
        self.input_name = session.get_inputs()[0].name
        self.output_name = session.get_outputs()[0].name
        self.observation_shape = tuple(obs_shape)
        self.action_dim = int(action_dim)
        self.geometry = geometry
        self.env_id = env_id
        obs_size = int(np.prod(obs_shape))
        self.state_dim = int(geometry.dim) if geometry is not None else obs_size
        if obs_normalization is not None:
            obs_normalization.check(self.observation_shape, obs_normalization.source)
        self.obs_normalization = obs_normalization
        self.action_rescale = action_rescale
        self.action_space = action_space
        self.chunk = int(chunk)
        self.fixed_batch = fixed_batch  # the graph takes batches of exactly this size (None: any size)
        self.algorithm = "ONNX"

    def _observations(self, states: np.ndarray) -> np.ndarray:
        obs = observations(self.geometry, states, self.state_dim, self.observation_shape)
        return obs if self.obs_normalization is None else self.obs_normalization(obs)

    def raw_actions(self, obs: np.ndarray) -> np.ndarray:
        """The graph's output for ``(M, *obs_shape)`` float32 observations, ``(M, m)`` (in batches of the
        graph's fixed size, the last one padded, when it has one)."""
        if len(obs) == 0:
            return np.empty((0, self.action_dim), dtype=np.float32)
        size = self.fixed_batch or self.chunk
        outs = []
        for lo in range(0, len(obs), size):
            part = obs[lo : lo + size]
            rows = len(part)
            if self.fixed_batch is not None and rows < size:  # pad with the last row
                part = np.concatenate([part, np.repeat(part[-1:], size - rows, axis=0)])
            try:
                out = np.asarray(self.session.run([self.output_name], {self.input_name: part})[0])
            except Exception as err:  # onnxruntime's own exceptions
                raise ValueError(f"{self.path}: onnxruntime fails to evaluate the graph on {len(part)} "
                                 f"observations ({type(err).__name__}: {str(err)[:300]})") from None
            outs.append(out.reshape(len(part), self.action_dim)[:rows])
        return outs[0] if len(outs) == 1 else np.concatenate(outs)

    def _finish(self, actions: np.ndarray) -> np.ndarray:
        if self.action_rescale is not None:
            return self.action_rescale(actions)
        if self.action_space is not None:  # as the env clips them
            return np.clip(actions, self.action_space.low, self.action_space.high)
        return actions

    def __call__(self, states: np.ndarray) -> np.ndarray:
        obs = np.ascontiguousarray(self._observations(states), dtype=np.float32)
        if len(obs) == 0:
            return np.empty((0, self.action_dim), dtype=np.float32)
        raw = self.raw_actions(obs)
        bad = ~np.isfinite(raw).all(axis=1)
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            state = np.asarray(states, dtype=np.float64).reshape(len(obs), -1)[first]
            raise ValueError(f"{self.path}: the graph's actions are not finite (NaN or Inf) at "
                             f"{int(bad.sum())} of {len(obs)} states, the first at state "
                             f"{np.round(state, 6).tolist()}: the controller (or its observation "
                             "normalisation) is broken there")
        return self._finish(raw)


class OnnxTorchStatePolicy(OnnxStatePolicy):
    """An :class:`OnnxStatePolicy` whose graph has a checked torch twin: ``torch_actions`` for the
    verifier's gradient attack."""

    def __init__(self, session: Any, obs_shape: tuple[int, ...], action_dim: int, twin: TorchTwin,
                 **kwargs: Any) -> None:
        super().__init__(session, obs_shape, action_dim, **kwargs)
        self.twin = twin

    def torch_actions(self, states: torch.Tensor) -> torch.Tensor:
        """``pi(states)`` through the torch twin, differentiable, ``(M, n) -> (M, m)`` float32."""
        s = torch_observations(self.geometry, states)
        if self.obs_normalization is not None:
            s = self.obs_normalization.torch(s)
        a = self.twin(s.reshape(len(s), *self.observation_shape)).reshape(len(s), self.action_dim)
        a = a.to(torch.float32)
        if self.action_rescale is not None:
            return self.action_rescale.torch(a)
        if self.action_space is not None:
            lo = torch.as_tensor(self.action_space.low, dtype=torch.float32)
            hi = torch.as_tensor(self.action_space.high, dtype=torch.float32)
            return torch.clamp(a, lo, hi)
        return a


def _constants(graph: Any) -> dict[str, np.ndarray]:
    """The graph's small constant tensors by name: initializers and ``Constant`` nodes' values (a few
    elements each: the shapes and counts that the size checks read)."""
    from onnx import numpy_helper

    out = {}
    tensors = [(t.name, t) for t in graph.initializer]
    tensors += [(n.output[0], a.t) for n in _nodes(graph) if n.op_type == "Constant" for a in n.attribute
                if a.name == "value"]
    for name, tensor in tensors:
        if int(np.prod(tensor.dims)) <= 16:
            out[name] = numpy_helper.to_array(tensor)
    return out


def check_sizes(model: Any, path: Path) -> None:
    """Refuse a graph that would allocate more than ``MAX_CONSTANT_BYTES`` for a tensor of a constant
    shape (``ConstantOfShape``, ``Expand``) or loop more than ``MAX_LOOP_TRIPS`` times, read off its
    constants before anything runs."""
    consts = _constants(model.graph)
    for node in _nodes(model.graph):
        name = f"{node.op_type} node {node.name or node.output[0]!r}"
        shape_input = {"ConstantOfShape": 0, "Expand": 1}.get(node.op_type)
        if shape_input is not None and len(node.input) > shape_input and node.input[shape_input] in consts:
            shape = consts[node.input[shape_input]].astype(np.float64).reshape(-1)
            size = float(np.prod(np.maximum(shape, 0))) * 8
            if size > MAX_CONSTANT_BYTES:
                raise ValueError(f"{path}: the graph's {name} makes a tensor of shape "
                                 f"{shape.astype(int).tolist()} ({size / 2**30:.3g} GiB), more than the "
                                 f"{MAX_CONSTANT_BYTES / 2**20:.0f} MiB a controller needs: refused before "
                                 "running it")
        if node.op_type == "Loop" and node.input and node.input[0] in consts:
            trips = int(consts[node.input[0]].reshape(-1)[0])
            if trips > MAX_LOOP_TRIPS:
                raise ValueError(f"{path}: the graph's {name} runs up to {trips} iterations (more than "
                                 f"{MAX_LOOP_TRIPS}): no controller step needs that; refused before running "
                                 "it")


def _timed_run(session: Any, output: str, feed: dict[str, np.ndarray], seconds: float, path: Path
               ) -> np.ndarray:
    """One ``session.run`` stopped after ``seconds`` (onnxruntime's terminate flag), ValueError then."""
    import threading

    import onnxruntime as ort

    options = ort.RunOptions()
    options.log_severity_level = 4
    timer = threading.Timer(seconds, lambda: setattr(options, "terminate", True))
    timer.start()
    try:
        return np.asarray(session.run([output], feed, options)[0])
    except Exception as err:  # onnxruntime's own exceptions
        if options.terminate:
            raise ValueError(f"{path}: evaluating the graph once on {len(next(iter(feed.values())))} "
                             f"observations took more than {seconds:g} s (a Loop with a huge trip count?): "
                             "refused") from None
        raise ValueError(f"{path}: onnxruntime fails to evaluate the graph ({type(err).__name__}: "
                         f"{str(err)[:300]})") from None
    finally:
        timer.cancel()


def probe_graph(policy: OnnxStatePolicy, obs_shape: tuple[int, ...], batch: int | None,
                seconds: float | None = None) -> None:
    """Evaluate the graph once (module docstring): the output's shape, and the rows' independence of
    the batch. ``batch``: the graph's fixed batch size (None: free); ``seconds``: the time limit of each
    evaluation (None: ``PROBE_SECONDS``)."""
    path, n = policy.path, batch or PROBE_STATES
    seconds = PROBE_SECONDS if seconds is None else seconds
    obs = np.random.default_rng(1).normal(size=(n, *obs_shape)).astype(np.float32)
    feed = {policy.input_name: obs}
    out = _timed_run(policy.session, policy.output_name, feed, seconds, path)
    if out.ndim < 1 or out.shape[0] != n or out.size != n * policy.action_dim:
        raise ValueError(f"{path}: the graph's output has shape {list(out.shape)} for a batch of {n} "
                         f"observations; a controller of this env gives ({n}, {policy.action_dim}): one "
                         f"action of {policy.action_dim} numbers per observation")
    if batch is not None:
        return
    out = out.reshape(n, policy.action_dim)
    for rows in (obs[:1], obs[n // 2 :]):
        alone = _timed_run(policy.session, policy.output_name, {policy.input_name: rows}, seconds, path)
        expected = out[: len(rows)] if len(rows) == 1 else out[n // 2 :]
        gap = float(np.max(np.abs(alone.reshape(expected.shape) - expected)))
        if not gap <= 1e-4 * (1.0 + float(np.max(np.abs(expected)))):
            raise ValueError(f"{path}: the graph's action for an observation depends on the other "
                             f"observations of its batch (they differ by {gap:.3g} between a batch of {n} "
                             f"and of {len(rows)}): a state policy acts on each state alone; export the "
                             "controller without operators across the batch (a ReduceMean or a BatchNorm in "
                             "training mode)")


def _static_dims(value_info: Any) -> list[int | None]:
    dims = value_info.type.tensor_type.shape.dim
    return [int(d.dim_value) if d.HasField("dim_value") else None for d in dims]


def load_onnx_policy(path: str | os.PathLike[str], env_id: str | None = None, *, env_config: Any = None,
                     vecnormalize: ObsNormalization | None = None,
                     action_rescale: tuple[Any, Any] | None = None) -> OnnxStatePolicy:
    """Load ``path`` (an ONNX graph: observations -> actions) as a ``StatePolicy``; see the module
    docstring. ``env_id`` (with ``env_config``) gives the observation map and the action box, whose
    shapes the graph's input and output must have."""
    onnx, _ = _require_onnx()
    path = Path(path)
    model = read_onnx(path)
    check_sizes(model, path)
    graph = model.graph
    init_names = {t.name for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in init_names]
    if len(inputs) != 1 or not len(graph.output):
        raise ValueError(f"{path}: the graph needs one input (the observations) and an output (the "
                         f"actions); it has {len(inputs)} inputs and {len(graph.output)} outputs")
    for what, vi in (("input", inputs[0]), ("output", graph.output[0])):
        if vi.type.tensor_type.elem_type != onnx.TensorProto.FLOAT:
            raise ValueError(f"{path}: its {what} {vi.name!r} is not a float32 tensor")
    in_dims, out_dims = _static_dims(inputs[0]), _static_dims(graph.output[0])
    if len(in_dims) < 2 or any(d is None for d in in_dims[1:]):
        raise ValueError(f"{path}: its input must be (batch, observation...) with a fixed observation "
                         f"shape, got {in_dims}")
    obs_shape = tuple(int(d) for d in in_dims[1:])  # type: ignore[arg-type]
    geometry, act_space, rescaled = None, None, None
    if env_id is not None:
        from training.envs import config_of, env_spec

        spec = env_spec(env_id, config_of(env_config))
        geometry, act_space = spec.geometry, spec.action_space
        if tuple(spec.observation_space.shape) != obs_shape:
            raise ValueError(f"{path}: the graph observes shape {obs_shape}, {env_id} gives "
                             f"{tuple(spec.observation_space.shape)}")
        if action_rescale is not None:
            rescaled = ActionRescale(action_rescale[0], action_rescale[1], act_space)
    elif action_rescale is not None:
        raise ValueError(f"{path}: action_rescale maps the graph's actions onto an env's action space: pass "
                         "env_id too")
    action_dim = int(np.prod(act_space.shape)) if act_space is not None else (
        int(np.prod(out_dims[1:])) if len(out_dims) >= 2 and all(d is not None for d in out_dims[1:])
        else None)
    if action_dim is None:
        raise ValueError(f"{path}: the output's action size is not fixed ({out_dims}): pass env_id")
    if env_id is not None and action_rescale is None:
        check_action_range(model, path, env_id, act_space)
    session = _session(model, path)
    common = dict(path=path, geometry=geometry, env_id=env_id, obs_normalization=vecnormalize,
                  action_rescale=rescaled, action_space=act_space)
    batch = in_dims[0]
    plain = OnnxStatePolicy(session, obs_shape, action_dim, fixed_batch=batch, **common)
    probe_graph(plain, obs_shape, batch)
    if batch is not None:  # e.g. SB3's documented export: batch 1; run it on any batch if that agrees
        free = _free_batch_policy(model, plain, obs_shape, action_dim, common)
        if free is not None:
            plain, session = free, free.session
    try:
        twin = TorchTwin(model)
        twin.eval()
        probe = np.random.default_rng(0).normal(size=(TWIN_CHECK_STATES, *obs_shape)).astype(np.float32)
        with torch.no_grad():
            got = twin(torch.as_tensor(probe)).reshape(len(probe), action_dim).numpy()
        gap = float(np.max(np.abs(got - plain.raw_actions(probe))))
        if not gap <= TWIN_TOLERANCE:
            raise TwinUnsupported(f"the twin differs from onnxruntime by {gap:.3g}")
    except (TwinUnsupported, RuntimeError, KeyError, ValueError) as err:
        log.info(f"{path}: no torch twin of the graph ({err}); the gradient attack uses finite differences")
        return plain
    return OnnxTorchStatePolicy(session, obs_shape, action_dim, twin, fixed_batch=plain.fixed_batch, **common)


def _session(model: Any, path: Path) -> Any:
    """An onnxruntime session of ``model`` on the CPU, one thread, no custom-op library."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 4  # its errors come back as exceptions, with the file named
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(model.SerializeToString(), sess_options=options,
                                    providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime's own exceptions
        raise ValueError(f"{path}: onnxruntime cannot run the graph ({type(err).__name__}: {err})") from err


def _free_batch_policy(model: Any, fixed: OnnxStatePolicy, obs_shape: tuple[int, ...], action_dim: int,
                       common: dict[str, Any]) -> OnnxStatePolicy | None:
    """The graph with the batch axis of its input and outputs freed, when that graph gives the fixed one's
    actions row for row on probe observations (and passes :func:`probe_graph`); None otherwise (the fixed
    graph is then run in batches of its size)."""
    import onnx

    batch = fixed.fixed_batch
    free = onnx.ModelProto()
    free.CopyFrom(model)
    for vi in [*free.graph.input, *free.graph.output]:
        dims = vi.type.tensor_type.shape.dim
        if vi.name in (fixed.input_name, *[o.name for o in free.graph.output]) and len(dims) and \
                dims[0].HasField("dim_value") and dims[0].dim_value == batch:
            dims[0].Clear()
            dims[0].dim_param = "batch"
    del free.graph.value_info[:]  # intermediate shapes recorded for the fixed batch
    try:
        policy = OnnxStatePolicy(_session(free, fixed.path), obs_shape, action_dim, **common)
        probe_graph(policy, obs_shape, None)
        obs = np.random.default_rng(2).normal(size=(PROBE_STATES, *obs_shape)).astype(np.float32)
        want, got = fixed.raw_actions(obs), policy.raw_actions(obs)
    except ValueError as err:
        log.info(f"{fixed.path}: the graph's batch size is fixed at {batch} and it does not run on other "
                 f"batch sizes ({err}); it is evaluated in batches of {batch} (slower: export it with a "
                 "dynamic batch axis, torch.onnx.export(..., dynamic_axes={input: {0: 'batch'}}))")
        return None
    gap = float(np.max(np.abs(got - want)))
    if not gap <= 1e-5 * (1.0 + float(np.max(np.abs(want)))):
        log.info(f"{fixed.path}: the graph's batch size is fixed at {batch}, and with a free batch size it "
                 f"gives other actions (by {gap:.3g}); it is evaluated in batches of {batch}")
        return None
    log.debug(f"{fixed.path}: the graph's batch size is fixed at {batch}; it runs with a free batch size "
              "(the same actions on the probe observations)")
    return policy


__all__ = ["ActionRangeWarning", "OnnxStatePolicy", "OnnxTorchStatePolicy", "TorchTwin", "load_onnx_policy",
           "output_range", "read_onnx"]
