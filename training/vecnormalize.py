"""SB3 ``VecNormalize`` observation statistics, read without running code from the file.

A policy trained under ``VecNormalize`` acts on normalised observations, so verifying it needs the
statistics SB3 saved with ``VecNormalize.save(path)`` (a pickle) or the same numbers in an ``.npz``:

- ``.pkl``: read with :class:`RestrictedUnpickler`, which admits only numpy arrays, dtypes and scalars
  (numeric, never ``object``), and stand-ins that keep the plain state of SB3's ``RunningMeanStd`` and
  ``VecNormalize`` (and of gymnasium's spaces and numpy's random generators, which the pickle holds and
  nothing here uses). No class of the file is instantiated and no function of it is called: every other
  global (``os.system``, ``builtins.eval``, any ``__reduce__`` payload) is refused with
  ``PolicyLoadRefused``.
- ``.npz``: ``mean``, ``var`` (the observation's running mean and variance), ``clip_obs`` and
  ``epsilon`` (``norm_obs`` optional, default true), loaded with ``allow_pickle=False``::

      np.savez("stats.npz", mean=venv.obs_rms.mean, var=venv.obs_rms.var, clip_obs=venv.clip_obs,
               epsilon=venv.epsilon)

The observation is then normalised with SB3's arithmetic (``VecNormalize.normalize_obs``): float32 env
observations minus the float64 mean, over ``sqrt(var + epsilon)``, clipped to ``[-clip_obs, clip_obs]``,
cast to float32.
"""

from __future__ import annotations

import io
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.limits import regular_file

MAX_FILE_BYTES = 64 * 2**20  # a VecNormalize pickle is a few kB


class _PlainState:
    """Stand-in for a class of the pickle: holds the state it is given, runs nothing."""

    qualname = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _RunningMeanStdState(_PlainState):
    qualname = "stable_baselines3.common.running_mean_std.RunningMeanStd"


class _VecNormalizeState(_PlainState):
    qualname = "stable_baselines3.common.vec_env.vec_normalize.VecNormalize"


class _IgnoredState(_PlainState):
    """A gymnasium space or a numpy random generator in the pickle: kept opaque, never used."""

    qualname = "ignored"


def _ignored(*args: Any, **kwargs: Any) -> _IgnoredState:
    return _IgnoredState()


def _refuse(what: str) -> Exception:
    from training.policy_io import PolicyLoadRefused

    return PolicyLoadRefused(what)


def _dtype(*args: Any) -> np.dtype:
    dt = np.dtype(*args[:1])  # numpy pickles np.dtype(name, align, copy); only the name matters
    if dt.hasobject:
        raise _refuse(f"the pickle holds an object dtype ({dt})")
    return dt


def _reconstruct(cls: Any, shape: Any, dtype_code: Any) -> np.ndarray:
    if cls is not np.ndarray:
        raise _refuse(f"the pickle builds an array of class {cls!r}, not numpy.ndarray")
    return np.ndarray.__new__(np.ndarray, (0,), dtype=np.uint8)


def _scalar(dtype: Any, data: Any = None) -> Any:
    if not isinstance(dtype, np.dtype) or dtype.hasobject or not isinstance(data, bytes):
        raise _refuse("the pickle holds a numpy scalar that is not plain numbers")
    return np.frombuffer(data, dtype=dtype, count=1)[0]


def _frombuffer(buffer: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    """numpy's pickle of an array at protocol 5 (cloudpickle's): raw bytes, a dtype, a shape."""
    if not isinstance(dtype, np.dtype) or dtype.hasobject or order not in ("C", "F"):
        raise _refuse("the pickle holds an array that is not plain numbers")
    if not isinstance(buffer, (bytes, bytearray, pickle.PickleBuffer)):
        raise _refuse("the pickle holds an array without a byte buffer")
    if not isinstance(shape, tuple) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise _refuse(f"the pickle holds an array of shape {shape!r}")
    return np.frombuffer(bytes(buffer), dtype=dtype).reshape(shape, order=order).copy()


_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_ALLOWED: dict[tuple[str, str], Any] = {
    ("numpy", "dtype"): _dtype,
    ("numpy", "ndarray"): np.ndarray,
    **{(m, "_reconstruct"): _reconstruct for m in _NUMPY_CORE},
    **{(m, "scalar"): _scalar for m in _NUMPY_CORE},
    **{(m, "_frombuffer"): _frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"): _RunningMeanStdState,
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"): _VecNormalizeState,
    ("gymnasium.spaces.box", "Box"): _IgnoredState,
    ("gymnasium.spaces.discrete", "Discrete"): _IgnoredState,
    ("gymnasium.spaces.dict", "Dict"): _IgnoredState,
    ("numpy.random._pickle", "__generator_ctor"): _ignored,
    ("numpy.random._pickle", "__bit_generator_ctor"): _ignored,
    ("numpy.random._pickle", "__randomstate_ctor"): _ignored,
    ("numpy.random._pcg64", "PCG64"): _IgnoredState,
    ("numpy.random._mt19937", "MT19937"): _IgnoredState,
    ("numpy.random.bit_generator", "SeedSequence"): _IgnoredState,
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"): _ignored,
}


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only the globals of :data:`_ALLOWED` (numpy arrays, dtypes and
    scalars; stand-ins for the rest), so unpickling runs no code of the file."""

    def find_class(self, module: str, name: str) -> Any:
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise _refuse(f"the pickle refers to {module}.{name}, which is neither a numpy array nor the "
                          "plain state of a VecNormalize; it would run code if unpickled") from None

    def persistent_load(self, pid: Any) -> Any:
        raise _refuse("the pickle refers to persistent objects")


def restricted_loads(data: bytes, what: str) -> Any:
    """``pickle.loads`` through :class:`RestrictedUnpickler`; arrays come back numeric (no object)."""
    from training.policy_io import PolicyLoadRefused

    try:
        out = RestrictedUnpickler(io.BytesIO(data)).load()
    except PolicyLoadRefused as err:
        raise PolicyLoadRefused(f"{what}: {err}") from None
    except Exception as err:  # a truncated or malformed pickle
        raise ValueError(f"{what}: not a readable pickle ({type(err).__name__}: {err})") from err
    return out


@dataclass(frozen=True)
class ObsNormalization:
    """SB3's ``VecNormalize.normalize_obs`` for Box observations (see the module docstring)."""

    mean: np.ndarray
    var: np.ndarray
    clip_obs: float
    epsilon: float
    norm_obs: bool = True
    source: str = ""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.norm_obs:
            return obs
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs,
                       self.clip_obs).astype(np.float32)

    def torch(self, obs: Any) -> Any:
        """The same in torch (differentiable in ``obs``; float64 inside, float32 out, as SB3 computes)."""
        import torch

        if not self.norm_obs:
            return obs
        mean = torch.as_tensor(self.mean, dtype=torch.float64)
        scale = torch.sqrt(torch.as_tensor(self.var, dtype=torch.float64) + self.epsilon)
        z = (obs.to(torch.float64) - mean) / scale
        return torch.clamp(z, -self.clip_obs, self.clip_obs).to(torch.float32)

    def check(self, obs_shape: tuple[int, ...], path: str | os.PathLike[str]) -> None:
        if self.mean.shape != tuple(obs_shape) or self.var.shape != tuple(obs_shape):
            raise ValueError(f"{path}: VecNormalize statistics of shape {self.mean.shape} do not fit the "
                             f"policy's observation of shape {tuple(obs_shape)}")


def _number(value: Any, name: str, path: Path) -> float:
    try:
        x = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {name} is not a number ({value!r})") from None
    if not np.isfinite(x) or x < 0:
        raise ValueError(f"{path}: {name} must be a finite number >= 0, got {x}")
    return x


def _array(value: Any, name: str, path: Path) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "fiu" or a.ndim < 1 or not np.all(np.isfinite(a)):
        raise ValueError(f"{path}: {name} must be a finite numeric array, got {a.dtype} {a.shape}")
    return a.astype(np.float64)


def _from_fields(mean: Any, var: Any, clip_obs: Any, epsilon: Any, norm_obs: Any, path: Path
                 ) -> ObsNormalization:
    m, v = _array(mean, "the observation mean", path), _array(var, "the observation variance", path)
    if m.shape != v.shape or np.any(v < 0):
        raise ValueError(f"{path}: mean {m.shape} and variance {v.shape} must have one shape, var >= 0")
    eps = _number(epsilon, "epsilon", path)
    if bool(norm_obs) and np.any(v + eps <= 0):
        zero = np.flatnonzero((v + eps).reshape(-1) <= 0).tolist()[:5]
        raise ValueError(f"{path}: the observation variance is 0 at {zero} and epsilon is 0, so observations "
                         "would be divided by 0: VecNormalize's epsilon (1e-8 by default) must be > 0")
    return ObsNormalization(m, v, _number(clip_obs, "clip_obs", path), eps, bool(norm_obs), str(path))


def load_vecnormalize(path: str | os.PathLike[str]) -> ObsNormalization:
    """The observation statistics of ``VecNormalize.save(path)`` (.pkl) or of an ``.npz`` (see the module
    docstring), read without running code from the file."""
    path = Path(path)
    if not regular_file(path, "VecNormalize statistics file"):
        raise FileNotFoundError(f"VecNormalize statistics not found: {path}")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes is too large for VecNormalize statistics")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                fields = {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise ValueError(f"{path}: not a readable .npz without pickles ({err})") from err
        missing = {"mean", "var", "clip_obs", "epsilon"} - set(fields)
        if missing:
            raise ValueError(f"{path}: the .npz lacks {sorted(missing)}; it needs mean, var, clip_obs and "
                             "epsilon (np.savez(path, mean=venv.obs_rms.mean, var=venv.obs_rms.var, "
                             "clip_obs=venv.clip_obs, epsilon=venv.epsilon))")
        return _from_fields(fields["mean"], fields["var"], fields["clip_obs"], fields["epsilon"],
                            fields.get("norm_obs", True), path)
    obj = restricted_loads(path.read_bytes(), str(path))
    if not isinstance(obj, _VecNormalizeState) or not isinstance(obj.state, dict):
        raise ValueError(f"{path}: not a VecNormalize pickle (VecNormalize.save) nor an .npz of its "
                         "statistics")
    state = obj.state
    rms = state.get("obs_rms")
    if isinstance(rms, dict):
        raise ValueError(f"{path}: dict observations (a RunningMeanStd per key) are not supported")
    if not isinstance(rms, _RunningMeanStdState) or not isinstance(rms.state, dict):
        raise ValueError(f"{path}: its obs_rms is not a RunningMeanStd")
    missing = {"mean", "var"} - set(rms.state) or {"clip_obs", "epsilon"} - set(state)
    if missing:
        raise ValueError(f"{path}: the VecNormalize state lacks {sorted(missing)}")
    return _from_fields(rms.state["mean"], rms.state["var"], state["clip_obs"], state["epsilon"],
                        state.get("norm_obs", True), path)


def recorded_normalization(data: dict[str, Any], algorithm: str) -> bool:
    """Whether an SB3 zip's ``data`` records training under ``VecNormalize``. PPO and A2C keep the
    unnormalised first observation (``_last_original_obs``) only then; SAC, TD3 and DDPG keep it in any
    case (the previous observation without ``VecNormalize``), so their zips record nothing either way."""
    if algorithm not in ("PPO", "A2C"):
        return False
    entry = data.get("_last_original_obs")
    return isinstance(entry, dict) and isinstance(entry.get(":serialized:"), str)


__all__ = ["ObsNormalization", "RestrictedUnpickler", "load_vecnormalize", "recorded_normalization",
           "restricted_loads"]
