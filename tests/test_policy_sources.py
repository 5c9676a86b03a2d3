"""Controllers from elsewhere: SB3 under VecNormalize or RescaleAction, ONNX graphs, plain callables.

Every comparison is against what the deployed controller does: SB3's own ``predict`` on the observation
the wrapper hands it, over 10^4 states."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import safe_nav_envs  # noqa: F401
from training.policy import PolicyLoadRefused, load_policy
from training.vecnormalize import load_vecnormalize

STATES = 10_000


def _states(env_id: str, count: int = STATES, seed: int = 1) -> np.ndarray:
    env = gym.make(env_id)
    g = env.unwrapped.geometry
    env.close()
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(g.arena_lo, dtype=np.float64), np.asarray(g.arena_hi, dtype=np.float64)
    s = rng.uniform(lo, hi, size=(count, len(lo)))
    if g.dim > len(lo):  # the heading of the Dubins car
        s = np.column_stack([s, rng.uniform(-np.pi, np.pi, count)])
    return s


@pytest.fixture(scope="module")
def vecnormalized_sac(tmp_path_factory):
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    out = tmp_path_factory.mktemp("vecnormalize")
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("SafeLandNav-v0")]), clip_obs=1.5)
    model = SAC("MlpPolicy", venv, learning_starts=50, seed=0, verbose=0, device="cpu")
    model.learn(150)
    model.save(out / "sac.zip")
    venv.save(out / "vecnormalize.pkl")
    np.savez(out / "stats.npz", mean=venv.obs_rms.mean, var=venv.obs_rms.var, clip_obs=venv.clip_obs,
             epsilon=venv.epsilon)
    venv.training = False
    return out, model, venv


def test_vecnormalize_actions_are_sb3_deployed_predict(vecnormalized_sac) -> None:
    out, model, venv = vecnormalized_sac
    states = _states("SafeLandNav-v0")
    deployed = model.predict(venv.normalize_obs(states.astype(np.float32)), deterministic=True)[0]
    assert np.abs(venv.obs_rms.mean).max() > 1e-3  # the statistics are not the identity
    for stats in ("vecnormalize.pkl", "stats.npz"):
        policy = load_policy(out / "sac.zip", "SafeLandNav-v0", vecnormalize=out / stats)
        got = policy(states)
        assert np.max(np.abs(got - deployed)) <= 1e-6, stats
        assert np.array_equal(got, deployed), stats  # in fact bitwise
    # and the statistics matter: without them the actions differ
    plain = load_policy(out / "sac.zip", "SafeLandNav-v0")
    assert np.max(np.abs(plain(states) - deployed)) > 1e-3
    # the torch twin of the normalisation (gradient attack) agrees
    t = torch.as_tensor(states[:500], dtype=torch.float32)
    twin = policy.torch_actions(t).detach().numpy()
    assert np.max(np.abs(twin - deployed[:500])) <= 1e-5


def test_vecnormalize_pickle_reads_sb3_state_exactly(vecnormalized_sac) -> None:
    out, _, venv = vecnormalized_sac
    stats = load_vecnormalize(out / "vecnormalize.pkl")
    assert np.array_equal(stats.mean, venv.obs_rms.mean) and np.array_equal(stats.var, venv.obs_rms.var)
    assert stats.clip_obs == venv.clip_obs and stats.epsilon == venv.epsilon and stats.norm_obs


class _Payload:
    """Unpickling this runs ``os.system``: what a crafted VecNormalize file would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_vecnormalize_pickle_runs_nothing(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    top = tmp_path / "top.pkl"
    top.write_bytes(pickle.dumps(_Payload(marker)))
    nested = tmp_path / "nested.pkl"  # the payload hidden in a plain-looking state dict
    nested.write_bytes(pickle.dumps({"obs_rms": _Payload(marker), "clip_obs": 10.0, "epsilon": 1e-8}))
    builtin = tmp_path / "eval.pkl"
    builtin.write_bytes(b"cbuiltins\neval\n(S'__import__(\"os\").system(\"touch " + str(marker).encode()
                        + b"\")'\ntR.")
    for path in (top, nested, builtin):
        with pytest.raises(PolicyLoadRefused, match=r"(os|posix|builtins)\.(system|eval).*would run code"):
            load_vecnormalize(path)
        with pytest.raises(PolicyLoadRefused, match=str(path.name)):
            load_policy(Path(__file__), vecnormalize=path)
    assert not marker.exists()


def test_a_ppo_zip_trained_with_vecnormalize_is_refused_without_it(tmp_path: Path) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("SafeLandNav-v0")]))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    model.save(tmp_path / "ppo.zip")
    venv.save(tmp_path / "vn.pkl")
    with pytest.raises(PolicyLoadRefused, match="trained under VecNormalize.*--vecnormalize"):
        load_policy(tmp_path / "ppo.zip", "SafeLandNav-v0")
    venv.training = False
    policy = load_policy(tmp_path / "ppo.zip", "SafeLandNav-v0", vecnormalize=tmp_path / "vn.pkl")
    states = _states("SafeLandNav-v0", 2000)
    deployed = model.predict(venv.normalize_obs(states.astype(np.float32)), deterministic=True)[0]
    assert np.array_equal(policy(states), deployed)
    # a PPO zip trained without it loads without it
    plain = PPO("MlpPolicy", gym.make("SafeLandNav-v0"), n_steps=32, batch_size=32, n_epochs=1, seed=0,
                device="cpu")
    plain.learn(32)
    plain.save(tmp_path / "plain.zip")
    load_policy(tmp_path / "plain.zip", "SafeLandNav-v0")


def test_rescaled_actions_are_what_the_env_executes(tmp_path: Path) -> None:
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3 import SAC

    env = gym.make("SafeLandNav-v0")
    wrapped = RescaleAction(env, -1.0, 1.0)
    model = SAC("MlpPolicy", wrapped, learning_starts=50, seed=0, verbose=0, device="cpu")
    model.learn(100)
    model.save(tmp_path / "rescaled.zip")
    with pytest.raises(ValueError, match=r"RescaleAction.*action_rescale=\(-1, 1\).*--action-rescale -1,1"):
        load_policy(tmp_path / "rescaled.zip", "SafeLandNav-v0")
    policy = load_policy(tmp_path / "rescaled.zip", "SafeLandNav-v0", action_rescale=(-1, 1))
    states = _states("SafeLandNav-v0")
    agent = model.predict(states.astype(np.float32), deterministic=True)[0]  # in [-1, 1]
    executed = env.unwrapped.process_actions(np.stack([wrapped.action(a) for a in agent]))
    got = policy(states)
    assert np.max(np.abs(got - executed)) <= 1e-6
    assert np.array_equal(env.unwrapped.process_actions(got), got)  # already what the env clips to
    # the map itself: speed [-1, 1] -> [0, 1], heading [-1, 1] -> [-pi, pi]
    assert np.allclose(got, np.column_stack([(agent[:, 0] + 1) / 2, np.pi * agent[:, 1]]), atol=1e-6)
    assert np.max(np.abs(got - agent)) > 0.1
    twin = policy.torch_actions(torch.as_tensor(states[:500], dtype=torch.float32)).detach().numpy()
    assert np.max(np.abs(twin - executed[:500])) <= 1e-5
    with pytest.raises(ValueError, match="pass env_id"):
        load_policy(tmp_path / "rescaled.zip", action_rescale=(-1, 1))


def test_a_dubins_zip_without_env_id_says_to_pass_it(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", gym.make("SafeDubinsNav-v0"), seed=0, device="cpu")
    model.save(tmp_path / "dubins.zip")
    policy = load_policy(tmp_path / "dubins.zip")
    with pytest.raises(ValueError, match=r"\(M, 4\), got \(2, 3\).*env_id"):
        policy(np.zeros((2, 3)))
    assert load_policy(tmp_path / "dubins.zip", "SafeDubinsNav-v0")(np.zeros((2, 3))).shape == (2, 2)


# ------------------------------------------------------------------------------------------ ONNX
def _has_onnx() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))


needs_onnx = pytest.mark.skipif(not _has_onnx(), reason="the onnx extra is not installed")


class _Actor(torch.nn.Module):
    """SB3's documented export: the deterministic actor, its output in [-1, 1]."""

    def __init__(self, actor: torch.nn.Module) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs, deterministic=True)


def _export(module: torch.nn.Module, obs_dim: int, path: Path) -> None:
    torch.onnx.export(module, (torch.zeros(1, obs_dim),), str(path), input_names=["obs"],
                      output_names=["action"], dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
                      dynamo=False)


@needs_onnx
@pytest.mark.parametrize("env_id", ["SafeDubinsNav-v0", "SafeLandNav-v0"])
def test_onnx_actions_equal_sb3(tmp_path: Path, env_id: str) -> None:
    from stable_baselines3 import SAC

    from training.onnx_policy import OnnxTorchStatePolicy

    env = gym.make(env_id)
    model = SAC("MlpPolicy", env, learning_starts=20, seed=0, verbose=0, device="cpu")
    model.learn(60)
    model.save(tmp_path / "sac.zip")
    _export(_Actor(model.policy.actor), int(env.observation_space.shape[0]), tmp_path / "controller.onnx")
    sb3 = load_policy(tmp_path / "sac.zip", env_id)
    policy = load_policy(tmp_path / "controller.onnx", env_id, action_rescale=(-1, 1))
    assert isinstance(policy, OnnxTorchStatePolicy)  # the graph's torch twin serves the gradient attack
    states = _states(env_id)
    # the graph's own output, in [-1, 1], against SB3's actor: onnxruntime's float32 kernels (its tanh)
    # round differently from torch's by a few ulps
    obs = np.asarray(env.unwrapped.observation_from_state(states), dtype=np.float32)
    with torch.no_grad():
        squashed = model.policy.actor(torch.as_tensor(obs), deterministic=True).numpy()
    assert np.max(np.abs(policy.raw_actions(obs) - squashed)) <= 1e-6
    # the env's actions: the same, scaled by the half-width of the action box (pi for the land heading)
    half = (env.action_space.high - env.action_space.low) / 2
    gap = np.abs(policy(states) - sb3(states)) / half
    assert gap.max() <= 1e-6, gap.max()
    t = torch.tensor(states[:1000], dtype=torch.float32, requires_grad=True)
    twin = policy.torch_actions(t)
    assert np.max(np.abs(twin.detach().numpy() - sb3(states[:1000]))) <= 1e-5
    twin.sum().backward()
    assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0


def _graph(path: Path, domain: str = "", op: str = "Relu") -> Path:
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 2])
    y = helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])
    node = helper.make_node(op, ["obs"], ["action"], domain=domain)
    opsets = [helper.make_opsetid("", 17)] + ([helper.make_opsetid(domain, 1)] if domain else [])
    model = helper.make_model(helper.make_graph([node], "g", [x], [y]), opset_imports=opsets)
    path.write_bytes(model.SerializeToString())
    return path


@needs_onnx
def test_an_onnx_graph_with_a_custom_domain_is_refused(tmp_path: Path) -> None:
    plain = load_policy(_graph(tmp_path / "relu.onnx"), "SafeLandNav-v0")
    states = np.array([[0.5, -0.2], [-0.3, 0.4]], dtype=np.float32)
    expected = np.clip(np.maximum(states, 0), np.float32([0, -np.pi]), np.float32([1, np.pi]))
    assert np.array_equal(plain(states), expected)
    crafted = _graph(tmp_path / "custom.onnx", domain="com.attacker", op="RunShell")
    with pytest.raises(PolicyLoadRefused, match=r"custom\.onnx.*com\.attacker::RunShell.*custom operators"):
        load_policy(crafted, "SafeLandNav-v0")
    with pytest.raises(ValueError, match="not an ONNX model"):
        (tmp_path / "junk.onnx").write_bytes(b"\x08\x07garbage" * 10)
        load_policy(tmp_path / "junk.onnx", "SafeLandNav-v0")


@needs_onnx
def test_an_onnx_graph_the_twin_cannot_read_has_no_torch_actions(tmp_path: Path) -> None:
    policy = load_policy(_graph(tmp_path / "softsign.onnx", op="Softsign"), "SafeLandNav-v0")
    assert not callable(getattr(policy, "torch_actions", None))
    assert policy(np.array([[1.0, 1.0]])).shape == (1, 2)


def _squashing_graph(path: Path, batch: int | str, last: str = "Tanh", reshape: bool = False) -> Path:
    """obs (batch, 4) -> [Reshape to (batch, 4), a constant shape] -> Gemm (4 -> 2) -> Tanh or Clip(-1, 1):
    a 2-action controller of SafeDubinsNav-v0 whose actions lie in [-1, 1]."""
    from onnx import TensorProto, helper, numpy_helper

    weights = np.arange(8, dtype=np.float32).reshape(4, 2) / 8 - 0.4
    inits = [numpy_helper.from_array(weights, "w"), numpy_helper.from_array(np.float32([-1.0]), "lo"),
             numpy_helper.from_array(np.float32([1.0]), "hi")]
    nodes, first = [], "obs"
    if reshape:  # what breaks when the batch axis is freed: a shape constant with the export's batch
        inits.append(numpy_helper.from_array(np.array([batch, 4], dtype=np.int64), "shape"))
        nodes.append(helper.make_node("Reshape", ["obs", "shape"], ["flat"]))
        first = "flat"
    nodes.append(helper.make_node("MatMul", [first, "w"], ["pre"]))
    nodes.append(helper.make_node("Tanh", ["pre"], ["action"]) if last == "Tanh"
                 else helper.make_node("Clip", ["pre", "lo", "hi"], ["action"]))
    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [batch, 4])
    y = helper.make_tensor_value_info("action", TensorProto.FLOAT, [batch, 2])
    model = helper.make_model(helper.make_graph(nodes, "g", [x], [y], inits),
                              opset_imports=[helper.make_opsetid("", 17)])
    path.write_bytes(model.SerializeToString())
    return path


def _squashed(states: np.ndarray, last: str = "Tanh") -> np.ndarray:
    """What ``_squashing_graph`` computes, in [-1, 1]."""
    env = gym.make("SafeDubinsNav-v0")
    obs = np.asarray(env.unwrapped.observation_from_state(states), dtype=np.float32)
    pre = obs @ (np.arange(8, dtype=np.float32).reshape(4, 2) / 8 - 0.4)
    return np.tanh(pre) if last == "Tanh" else np.clip(pre, -1, 1)


@needs_onnx
@pytest.mark.parametrize("last", ["Tanh", "Clip"])
def test_an_onnx_controller_with_normalised_actions_needs_action_rescale(tmp_path: Path, last: str) -> None:
    """Its output squashed into [-1, 1] but the env's action box [0, 1] x [-1, 1]: without action_rescale
    the actions would be clipped, not mapped (off by up to 0.5): a warning says what to pass."""
    import warnings

    from training.onnx_policy import ActionRangeWarning

    path = _squashing_graph(tmp_path / "squashed.onnx", "batch", last)
    match = (rf"squashed\.onnx: the graph's output ends in {last}.*\[-1, 1\].*needs action_rescale=\(-1, 1\) "
             r"\(safe-nav verify --action-rescale -1,1\).*off by up to 0\.5")
    with pytest.warns(ActionRangeWarning, match=match):
        clipped = load_policy(path, "SafeDubinsNav-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ActionRangeWarning)  # told, or the env's own box: no warning
        policy = load_policy(path, "SafeDubinsNav-v0", action_rescale=(-1, 1))
        load_policy(path, "SafeDubinsNav-v0", action_rescale=([0.0, -1.0], [1.0, 1.0]))
        load_policy(_graph(tmp_path / "relu.onnx"), "SafeLandNav-v0")  # a Relu says nothing of its range
    states = _states("SafeDubinsNav-v0", 200)
    raw = _squashed(states, last)
    mapped = np.column_stack([(raw[:, 0] + 1) / 2, raw[:, 1]])
    assert np.max(np.abs(policy(states) - mapped)) <= 1e-6
    assert np.max(np.abs(clipped(states) - mapped)) > 0.1


@needs_onnx
@pytest.mark.parametrize("batch, reshape", [(1, False), (1, True), (3, True)])
def test_an_onnx_graph_with_a_fixed_batch_size_runs_on_any_batch(tmp_path: Path, batch: int,
                                                                reshape: bool) -> None:
    """SB3's documented export fixes the batch size at 1: the graph runs on any batch, with the batch axis
    freed when that gives the same actions, else in batches of its size (the last one padded)."""
    path = _squashing_graph(tmp_path / "fixed.onnx", batch, reshape=reshape)
    policy = load_policy(path, "SafeDubinsNav-v0", action_rescale=(-1, 1))
    assert policy.fixed_batch == (batch if reshape else None)
    for count in (1, 2, 7, 64):
        states = _states("SafeDubinsNav-v0", count, seed=count)
        raw = _squashed(states)
        assert np.max(np.abs(policy(states) - np.column_stack([(raw[:, 0] + 1) / 2, raw[:, 1]]))) <= 1e-6
    assert policy(np.zeros((0, 3))).shape == (0, 2)


@pytest.mark.expensive
@needs_onnx
def test_sb3s_documented_onnx_export_loads(tmp_path: Path) -> None:
    """SB3's documentation exports with one dummy observation and no dynamic axes: a batch fixed at 1."""
    import warnings

    from stable_baselines3 import SAC

    from training.onnx_policy import ActionRangeWarning, OnnxTorchStatePolicy

    env = gym.make("SafeDubinsNav-v0")
    model = SAC("MlpPolicy", env, learning_starts=20, seed=0, verbose=0, device="cpu")
    model.learn(40)
    model.save(tmp_path / "sac.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's notice of its legacy exporter
        torch.onnx.export(_Actor(model.policy.actor), torch.randn(1, 4), str(tmp_path / "sac.onnx"),
                          opset_version=17, input_names=["input"], dynamo=False)
    with pytest.warns(ActionRangeWarning, match="action_rescale=\\(-1, 1\\)"):
        load_policy(tmp_path / "sac.onnx", "SafeDubinsNav-v0")
    policy = load_policy(tmp_path / "sac.onnx", "SafeDubinsNav-v0", action_rescale=(-1, 1))
    assert isinstance(policy, OnnxTorchStatePolicy) and policy.fixed_batch is None
    states = _states("SafeDubinsNav-v0", 2000)
    sb3 = load_policy(tmp_path / "sac.zip", "SafeDubinsNav-v0")
    assert np.max(np.abs(policy(states) - sb3(states))) <= 1e-6

