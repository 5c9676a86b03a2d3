"""Loading a controller runs none of its code: crafted SB3 zips, bitwise equality with SB3's full load."""

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

from training.analytic import NominalModel
from training.envs import env_spec
from training.model_env import LearnedModelEnv, LearnedModelVecEnv
from training.policy import PolicyLoadRefused, detect_algorithm, load_policy

ENV = "SafeLandNav-v0"
SPEC = env_spec(ENV)
pytestmark = pytest.mark.filterwarnings("ignore")  # SB3's warnings about the physical-unit action box


class _Payload:
    """Unpickling this runs ``open(marker, "w")``: what a crafted policy file would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('the payload ran')",))


def _payload_b64(marker: Path) -> str:
    return base64.b64encode(pickle.dumps(_Payload(marker))).decode()


def _rewrite(src: Path, dst: Path, edit_data=None, replace: dict[str, bytes] | None = None) -> Path:
    """A copy of the SB3 zip ``src`` with its ``data`` JSON edited and some entries replaced."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            raw = zin.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(raw)
                edit_data(data)
                raw = json.dumps(data).encode()
            zout.writestr(name, (replace or {}).get(name, raw))
    return dst


def _states(count: int = 4096, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-2.0, -2.0], [8.0, 7.0], size=(count, 2))


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory) -> Path:
    """A tiny SAC trained for a few hundred steps (weights away from their initial values)."""
    vec = LearnedModelVecEnv(NominalModel(speed_scale=3.0), 2, SPEC, seed=0)
    model = SAC(
        "MlpPolicy",
        vec,
        learning_starts=50,
        batch_size=32,
        buffer_size=2000,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
        device="cpu",
    )
    model.learn(300)
    path = tmp_path_factory.mktemp("sac") / "sac.zip"
    model.save(path)
    return path


# ------------------------------------------------------------------ the safe load is SB3's policy, exactly
def test_safe_load_of_a_trained_sac_equals_sb3_full_load_bitwise(sac_zip):
    full = load_policy(sac_zip, ENV, trusted=True)
    safe = load_policy(sac_zip, ENV)
    from_file = load_policy(sac_zip)  # spaces parsed from the zip's plain text
    assert safe.algorithm == from_file.algorithm == full.algorithm == "SAC"
    s = _states()
    expected = full(s)
    np.testing.assert_array_equal(safe(s), expected)
    np.testing.assert_array_equal(from_file(s), expected)
    sb3 = SAC.load(sac_zip, device="cpu").predict(s.astype(np.float32), deterministic=True)[0]
    np.testing.assert_array_equal(safe(s), sb3)
    assert not isinstance(safe.model, SAC)  # only the policy network was built


@pytest.mark.parametrize(
    "algo, kwargs",
    [
        (PPO, {"policy_kwargs": {"net_arch": {"pi": [8, 8], "vf": [8]}}}),
        (A2C, {}),  # A2C's policy_kwargs names RMSprop: stored pickled, rebuilt from its plain text
        (TD3, {"buffer_size": 100}),
        (DDPG, {"buffer_size": 100}),
        (
            SAC,
            {
                "buffer_size": 100,
                "policy_kwargs": {"net_arch": {"pi": [8], "qf": [8, 8]}, "activation_fn": torch.nn.Tanh},
            },
        ),
    ],
)
def test_safe_load_equals_sb3_full_load_for_each_algorithm(algo, kwargs, tmp_path):
    model = algo("MlpPolicy", LearnedModelEnv(NominalModel(), SPEC), seed=1, device="cpu", **kwargs)
    path = tmp_path / "policy.zip"
    model.save(path)
    assert detect_algorithm(path) is algo
    safe = load_policy(path, ENV)
    assert safe.algorithm == algo.__name__
    s = _states(1000, seed=2)
    np.testing.assert_array_equal(safe(s), load_policy(path, ENV, trusted=True)(s))
    np.testing.assert_array_equal(safe(s), model.predict(s.astype(np.float32), deterministic=True)[0])


def test_loading_leaves_torch_rng_alone(sac_zip):
    before = torch.random.get_rng_state()
    load_policy(sac_zip, ENV)
    assert torch.equal(torch.random.get_rng_state(), before)


# ------------------------------------------------------------------ crafted zips: the payload never runs
def test_the_payload_is_live_under_sb3_full_load(sac_zip, tmp_path):
    """Sanity check of the crafted file: SB3's full load (trusted=True) does run it."""
    marker = tmp_path / "marker"

    def poison(data):
        data["policy_class"][":serialized:"] = _payload_b64(marker)

    crafted = _rewrite(sac_zip, tmp_path / "crafted.zip", poison)
    with pytest.raises(ValueError, match="could not load it"):
        load_policy(crafted, ENV, trusted=True)
    assert marker.read_text() == "the payload ran"


@pytest.mark.parametrize("with_env", [True, False])
def test_payload_in_every_pickled_entry_never_runs_and_the_load_succeeds(sac_zip, tmp_path, with_env):
    marker = tmp_path / "marker"
    poisoned: list[str] = []

    def poison(data):
        for key, value in data.items():
            if isinstance(value, dict) and ":serialized:" in value:
                value[":serialized:"] = _payload_b64(marker)
                poisoned.append(key)

    crafted = _rewrite(sac_zip, tmp_path / "crafted.zip", poison)
    assert {"policy_class", "observation_space", "action_space", "lr_schedule"} <= set(poisoned)
    policy = load_policy(crafted, ENV if with_env else None)
    assert not marker.exists()
    s = _states(500)
    np.testing.assert_array_equal(policy(s), load_policy(sac_zip, ENV, trusted=True)(s))
    assert detect_algorithm(crafted) is SAC
    assert not marker.exists()


def test_refusals_never_run_the_payload(sac_zip, tmp_path):
    marker = tmp_path / "marker"
    payload = _payload_b64(marker)

    def custom_class(data):  # a policy class of the file's own: only its pickle could rebuild it
        data["policy_class"].update({":serialized:": payload, "__module__": "evil.policies"})

    def pickled_kwargs(data):  # policy_kwargs naming a class that is not on the list
        data["policy_kwargs"] = {
            ":type:": "<class 'dict'>",
            ":serialized:": payload,
            "net_arch": [16, 16],
            "activation_fn": "<class 'evil.Activation'>",
        }

    def pickled_spaces(data):  # spaces with no plain-text copy, and no env_id to take them from
        for key in ("observation_space", "action_space"):
            data[key] = {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": payload}

    weights = io.BytesIO()
    torch.save({"actor.latent_pi.0.weight": _Payload(marker)}, weights)
    cases = [
        (custom_class, {}, ENV, "policy class \\(evil.policies.SACPolicy\\)"),
        (pickled_kwargs, {}, ENV, "policy_kwargs\\['activation_fn'\\]"),
        (pickled_spaces, {}, None, "pass env_id"),
        (None, {"policy.pth": weights.getvalue()}, ENV, "weights_only=True"),
    ]
    for i, (edit, replace, env_id, message) in enumerate(cases):
        crafted = _rewrite(sac_zip, tmp_path / f"crafted{i}.zip", edit, replace)
        with pytest.raises(PolicyLoadRefused, match=message) as err:
            load_policy(crafted, env_id)
        assert "--trust-policy-file" in str(err.value)
        assert not marker.exists(), message
    with pytest.raises(PolicyLoadRefused, match="policy class"):
        detect_algorithm(tmp_path / "crafted0.zip")
    assert not marker.exists()


def test_weights_that_do_not_fit_are_refused(sac_zip, tmp_path):
    def wider(data):
        data["policy_kwargs"]["net_arch"] = [32, 32]

    with pytest.raises(PolicyLoadRefused, match="do not fit"):
        load_policy(_rewrite(sac_zip, tmp_path / "wider.zip", wider), ENV)

    def huge(data):
        data["policy_kwargs"]["net_arch"] = [100_000, 100_000, 100_000]

    with pytest.raises(PolicyLoadRefused, match="net_arch"):
        load_policy(_rewrite(sac_zip, tmp_path / "huge.zip", huge), ENV)


def test_a_torch_whose_weights_only_is_unsafe_is_refused(sac_zip, monkeypatch):
    monkeypatch.setattr(torch, "__version__", "2.5.1+cpu")
    with pytest.raises(PolicyLoadRefused, match="upgrade torch"):
        load_policy(sac_zip, ENV)
