"""Algorithm 1 on a tiny budget, and the collect / train-model / train-policy commands."""

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from training import error_bound as eb
from training.agent import PolicyConfig
from training.data import TransitionData
from training.mbrl import MBRLConfig, run_mbrl
from training.model import LearnedModel, ModelConfig

ENV = "SafeLandNav-v0"
TINY_POLICY = PolicyConfig(
    episodes=(2,), n_envs=2, learning_starts=30, batch_size=32, net_arch=(16, 16), buffer_size=2000
)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.expensive
def test_two_iterations_append_policy_data_and_retrain(tmp_path, capsys, monkeypatch, cli_error):
    config = MBRLConfig(
        env_id=ENV,
        samples=120,
        iterations=2,
        policy_samples=60,
        eval_starts=2,
        model=ModelConfig(hidden=(16,), epochs=5),
        policy=TINY_POLICY,
    )
    report = run_mbrl(config, tmp_path)
    assert [it.iteration for it in report.iterations] == [0, 1]
    for folder, n in ((tmp_path, 120), (tmp_path / "iter1", 180)):
        for name in ("data.npz", "model.pt", "error_bound.json", "model_report.json", "policy_ep2.zip"):
            assert (folder / name).is_file(), folder / name
        data = TransitionData.load(folder / "data.npz", env_id=ENV)
        assert len(data) == n
        LearnedModel.load(folder / "model.pt", env_id=ENV)
        assert eb.load(folder / "error_bound.json").dim == 2
    assert TransitionData.load(tmp_path / "iter1" / "data.npz").source == "random+policy"
    assert (tmp_path / "mbrl_report.json").is_file()
    assert report.final.samples == 180
    # closed-loop calibration from the second iteration on, one bound file per checkpoint
    assert not (tmp_path / "error_bound_policy_ep2.json").exists()
    closed = tmp_path / "iter1" / "error_bound_policy_ep2.json"
    assert report.iterations[0].closed_loop == {} and set(report.final.closed_loop) == {"policy_ep2"}
    model = LearnedModel.load(tmp_path / "iter1" / "model.pt")
    bound = eb.load(closed, "local_episode")  # finds iter1/model.pt by name and hash
    assert bound.source == "closed-loop" and bound.coverage["episodes"] == 60
    s = np.zeros((3, 2))
    np.testing.assert_allclose(bound.at(s, np.zeros((3, 2))), bound.q * model.sigma(s, np.zeros((3, 2))))
    # the calibrate command: S0 starts, a held-out split, coverage of error_bound.json's bounds beside it
    from safe_nav.cli import main

    args = ["calibrate", "--run", str(tmp_path / "iter1"), "--policy", "policy_ep2.zip", "--seed", "3"]
    assert main([*args, "--episodes", "40", "--out", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "28 episodes" in out and "12 held out" in out and "local_episode" in out and "held-out" in out
    payload = json.loads((tmp_path / "b.json").read_text())
    assert payload["model_file"] == "iter1/model.pt" and set(payload["bounds"]) == set(eb.FILE_KINDS)
    assert set(payload["reference_coverage"]["coverage"]) == {"3sigma", "local"}  # 36 val: no conformal
    cli_error([*args, "--episodes", "20", "--out", str(tmp_path / "c.json")], "needs at least")
    # --report: starts only in the report's S_safe (here: a stand-in report, S_safe = the half x > 0, made
    # for this policy, model and env: their fingerprints)
    from safe_nav.runs import load_run
    from verifier.problem import fingerprints_of
    from verifier.report import SafetyReport

    with load_run(tmp_path / "iter1") as run:
        prints = fingerprints_of(run.env, run.model, run.policy("policy_ep2.zip"), None)

    class HalfSafe:
        fingerprints = prints

        def is_safe_start(self, states, geometry=None):
            return states[:, 0] > 0

    monkeypatch.setattr(SafetyReport, "load", classmethod(lambda cls, path: HalfSafe()))
    (tmp_path / "iter1" / "r.json").write_text("{}")  # --report, like --policy, is the run folder's file
    assert main([*args, "--episodes", "40", "--report", "r.json", "--out", str(tmp_path / "d.json")]) == 0
    report = tmp_path / "iter1" / "r.json"
    assert f"starts from S_safe of {report}" in capsys.readouterr().out
    assert json.loads((tmp_path / "d.json").read_text())["calibration"]["starts"] == f"S_safe of {report}"
    cli_error([*args, "--report", "none.json"], r"--report none\.json: no such file in the run folder .*iter1"
              r"/none\.json\) nor in the working directory")


@pytest.mark.expensive
def test_cli_collect_train_model_train_policy(tmp_path, capsys, monkeypatch):
    import training.agent as ag
    from safe_nav.cli import build_parser, main

    monkeypatch.setattr(ag, "PolicyConfig", lambda: replace(TINY_POLICY))
    parser = build_parser()
    for name in ("collect", "train-model", "train-policy"):
        assert name in parser._subparsers._group_actions[0].choices
    out = tmp_path / "run"
    common = ["--env", ENV, "--seed", "1", "--out", str(out), "--no-progress"]
    assert main(["collect", "--samples", "250", *common]) == 0
    assert "collect: 250 transitions" in capsys.readouterr().out
    assert main(["train-model", "--samples", "250", "--hidden", "16", *common]) == 0
    line = capsys.readouterr().out
    assert "val MSE" in line and "bound 3sigma" in line and "conformal" in line
    assert len(LearnedModel.load(out / "model.pt").info) > 0
    assert main(["train-policy", "--episodes", "1,2", "--eval-starts", "2", *common]) == 0
    line = capsys.readouterr().out
    assert "learnt model return" in line and "real env return" in line and "collisions/episode" in line
    assert {p.name for p in out.iterdir()} >= {
        "data.npz",
        "model.pt",
        "error_bound.json",
        "policy_ep1.zip",
        "policy_ep2.zip",
        "policy_report.json",
    }
    with pytest.raises(SystemExit):
        main(["train-policy", "--episodes", "0,x", *common])
    assert np.isfinite(eb.load(out / "error_bound.json", "conformal").d).all()
