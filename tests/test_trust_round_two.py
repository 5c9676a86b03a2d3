"""Issue 31: a bound is the bound of the policy it names, nothing a user made is lost, names resolve in
the run folder. Each test fails on the code before the issue's fix."""

from __future__ import annotations

import json
import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest

from safe_nav.cli import main
from safe_nav.runs import load_run, resolve_bound
from tests.helpers import tiny_mbrl_run
from training import bound_checks
from training import error_bound as eb

ENV = "SafeLandNav-v0"
pytestmark = pytest.mark.filterwarnings("ignore")


@pytest.fixture(scope="module")
def tiny_source(tmp_path_factory):
    """A tiny run folder (one model, checkpoints after 1 and 3 episodes) with the closed-loop bound of
    policy_ep3.zip; tests copy it (``tiny``) before changing anything."""
    folder = tmp_path_factory.mktemp("tiny") / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tiny_mbrl_run(folder)
        with load_run(folder) as run:
            resolve_bound(run, run.path / "policy_ep3.zip")
    return folder


@pytest.fixture
def tiny(tiny_source, tmp_path):
    return shutil.copytree(tiny_source, tmp_path / "run")


def _rewrite(path, edit, digest: bool = True) -> None:
    """Apply ``edit`` to a bound file's JSON; ``digest``: recompute its digest (a careful forger), else
    drop it and call it a version-2 file (one of before digests), so that only the other checks can
    catch the edit."""
    payload = json.loads(path.read_text())
    edit(payload)
    payload.pop(bound_checks.DIGEST_KEY, None)
    if digest:
        payload[bound_checks.DIGEST_KEY] = bound_checks.payload_digest(payload)
    else:
        payload["version"] = 2
    path.write_text(json.dumps(payload))


# ------------------------------------------------------------------ 2. a bound is its policy's bound
def test_a_named_kind_refuses_the_bound_file_of_another_policy(tiny) -> None:
    own = tiny / "error_bound_policy_ep3.json"
    shutil.copy(own, tiny / "error_bound_policy_ep1.json")  # a copied file: ep3's bound under ep1's name
    with load_run(tiny) as run:
        assert resolve_bound(run, run.path / "policy_ep3.zip", "conformal")[0].source == "closed-loop"
        with pytest.raises(ValueError, match="another policy file"):
            resolve_bound(run, run.path / "policy_ep1.zip", "conformal")
        shutil.copy(own, tiny / "error_bound.json")  # ... or over the validation split's file
        with pytest.raises(ValueError, match="another policy file"):
            resolve_bound(run, run.path / "policy_ep1.zip", "3sigma", "validation")
        with pytest.raises(ValueError, match="without naming the policy"):
            run.bound("3sigma", calibration="validation")


def test_a_closed_loop_bound_without_a_policy_hash_is_refused(tiny) -> None:
    _rewrite(tiny / "error_bound_policy_ep3.json", lambda p: p.pop("policy_sha256"))
    with load_run(tiny) as run, pytest.raises(ValueError, match="records no policy_sha256"):
        resolve_bound(run, run.path / "policy_ep3.zip", "conformal")


def test_an_onnx_export_beside_the_zip_has_its_own_bound_file(tmp_path) -> None:
    zipped, onnx = tmp_path / "policy_ep600.zip", tmp_path / "policy_ep600.onnx"
    assert eb.policy_bound_name(zipped) == "error_bound_policy_ep600.json"  # unchanged for SB3's zips
    assert eb.policy_bound_name(onnx) != eb.policy_bound_name(zipped)
    zipped.write_bytes(b"zip"), onnx.write_bytes(b"onnx")
    assert eb.closed_loop_path(tmp_path, onnx) != eb.closed_loop_path(tmp_path, zipped)


def _scale_d(kind: str, factor: float):
    def edit(payload):
        payload["bounds"][kind]["d"] = [x * factor for x in payload["bounds"][kind]["d"]]
    return edit


def _set(kind: str, key: str, value):
    def edit(payload):
        payload["bounds"][kind][key] = value
    return edit


def _mean_d(payload):
    payload["bounds"]["conformal"]["coverage"]["mean_d"] = [1.0, 1.0]


EDITS = {
    "d / 100 (conformal)": (_scale_d("conformal", 0.01), "mean_d"),
    "d / 100 (3sigma)": (_scale_d("3sigma", 0.01), "3 std"),
    "mean_d contradicts d": (_mean_d, "mean_d"),
    "one value of d": (_set("conformal", "d", [0.01]), "1 value"),
    "alpha 7.5": (_set("conformal", "alpha", 7.5), "alpha"),
    "n -3": (_set("conformal", "n", -3), "n must be"),
    "n_episodes 0": (_set("local_episode", "n_episodes", 0), "n_episodes"),
    "coverage above 1": (lambda p: p["bounds"]["conformal"]["coverage"].update(step_coverage=1.5),
                         "step_coverage"),
}


@pytest.mark.parametrize("name", sorted(EDITS))
def test_edited_bound_values_are_refused(tiny, name: str) -> None:
    edit, match = EDITS[name]
    path = tiny / "error_bound_policy_ep3.json"
    kind = "local_episode" if "episodes" in name else "conformal"
    pristine = path.read_bytes()
    _rewrite(path, edit, digest=False)  # a file of before the digest: caught by the consistency checks
    with pytest.raises(ValueError, match=match):
        eb.load(path, kind)
    path.write_bytes(pristine)
    payload = json.loads(path.read_text())
    edit(payload)  # edited, digest left as it was
    path.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match="bounds_sha256"):
        eb.load(path, kind)


def test_bound_files_still_load_and_round_trip(tiny) -> None:
    path = tiny / "error_bound_policy_ep3.json"
    payload = json.loads(path.read_text())
    assert payload["version"] == eb.BOUND_VERSION and payload[bound_checks.DIGEST_KEY]
    with load_run(tiny) as run:
        bound = run.bound("conformal", run.path / "policy_ep3.zip", file=path)
    assert bound.coverage["step_coverage"] >= 0.0


def test_deeply_nested_json_names_the_file(tmp_path) -> None:
    path = tmp_path / "error_bound.json"
    path.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(ValueError, match=r"error_bound\.json.*nested too deeply"):
        eb.load(path)


# ------------------------------------------------------------------ 1. nothing a user made is lost
@pytest.mark.parametrize("target", ["model.pt", "policy_ep3.zip", "data.npz", "error_bound.json",
                                    "env_config.json", "policy_ep1.zip"])
def test_calibrate_out_never_replaces_a_user_file(tiny, cli_error, target: str) -> None:
    before = (tiny / target).read_bytes()
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--out", str(tiny / target),
               "--episodes", "4"], "calibrate --out")
    assert (tiny / target).read_bytes() == before


def test_calibrate_out_folder_says_so(tiny, cli_error) -> None:
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--out", str(tiny),
               "--episodes", "4"], "a folder; --out names the bound file")


def test_calibrate_of_a_policy_from_elsewhere_keeps_the_runs_bound(tiny, tmp_path) -> None:
    own = tiny / "error_bound_policy_ep3.json"
    before = own.read_bytes()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(tiny / "policy_ep1.zip", elsewhere / "policy_ep3.zip")  # another policy, the same name
    assert main(["calibrate", "--run", str(tiny), "--policy", str(elsewhere / "policy_ep3.zip"),
                 "--episodes", "40"]) == 0
    assert own.read_bytes() == before
    (theirs,) = tiny.glob("error_bound_policy_ep3_*.json")  # the name verify gives it, by its hash
    assert theirs == eb.closed_loop_path(tiny, elsewhere / "policy_ep3.zip")


# ------------------------------------------------------------------ 3. names resolve in --run
def test_a_policy_name_is_the_run_folders_not_the_working_directorys(tiny, tmp_path, monkeypatch) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    shutil.copy(tiny / "policy_ep1.zip", cwd / "policy_ep3.zip")
    monkeypatch.chdir(cwd)
    with load_run(tiny) as run:
        assert run.policy_path("policy_ep3.zip") == tiny / "policy_ep3.zip"


def test_calibrate_refuses_the_report_of_another_policy(tiny, cli_error) -> None:
    from safe_nav.runs import verify_policy

    with load_run(tiny) as run:
        bound = run.bound("3sigma", calibration="validation")
        report = verify_policy(run, run.policy("policy_ep1.zip"), bound, grid=41)
    report.save(tiny / "report_ep1.json")
    before = (tiny / "error_bound_policy_ep3.json").read_bytes()
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--report",
               str(tiny / "report_ep1.json"), "--episodes", "40"], "made for another policy")
    assert (tiny / "error_bound_policy_ep3.json").read_bytes() == before


def test_verified_policy_compares_the_model_and_bound_with_the_report() -> None:
    from tests.helpers import HORIZON, KinematicModel, heading
    from verifier.verification import verify
    from verifier.wrapper import VerifiedPolicy

    class Slower(KinematicModel):
        def predict(self, states, actions):
            return 0.5 * super().predict(states, actions)

    env = gym.make(ENV)
    east = heading(0.0)
    report = verify(env, KinematicModel(), east, (0.001, 0.001), grid=41, horizon=HORIZON,
                    with_true_dynamics=False)
    VerifiedPolicy(env, east, report, model=KinematicModel(), error_bound=(0.001, 0.001),
                   allow_unproven=True)  # its own: fine
    with pytest.raises(ValueError, match="another model"):
        VerifiedPolicy(env, east, report, model=Slower(), allow_unproven=True)
    with pytest.raises(ValueError, match="another bound"):
        VerifiedPolicy(env, east, report, error_bound=(0.01, 0.01), allow_unproven=True)


def test_train_model_never_replaces_a_model_without_saying_so(tiny, cli_error, capsys) -> None:
    before = {name: (tiny / name).read_bytes() for name in ("model.pt", "error_bound.json")}
    args = ["train-model", "--out", str(tiny), "--env", ENV, "--samples", "150", "--hidden", "8",
            "--ensemble", "1", "--no-progress"]
    cli_error(args, "already holds a model.pt and .* made with it .*policy_ep1.zip.*--force")
    assert {name: (tiny / name).read_bytes() for name in before} == before
    assert main([*args, "--force"]) == 0
    assert "previous model.pt" in capsys.readouterr().err
    (kept,) = tiny.glob("previous_model_*")
    assert {name: (kept / name).read_bytes() for name in before} == before


VERIFY = ["--policy", "policy_ep3.zip", "--grid", "41", "--no-progress"]


def _tree_bytes(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.expensive
def test_report_options_give_distinct_report_folders(tiny, capsys) -> None:
    assert main(["verify", "--run", str(tiny), *VERIFY, "--gt-starts", "20", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)["report"]
    kept = _tree_bytes(tiny / first.rsplit("/", 2)[-2])
    paths = {first}
    for extra in (["--gt-starts", "0", "--no-plots"], ["--gt-starts", "20", "--seed", "3"],
                  ["--gt-starts", "20", "--dtype", "float64"]):
        assert main(["verify", "--run", str(tiny), *VERIFY, *extra, "--json"]) == 0
        paths.add(json.loads(capsys.readouterr().out)["report"])
    assert len(paths) == 4  # four contents, four folders
    assert _tree_bytes(tiny / first.rsplit("/", 2)[-2]) == kept  # the first report and its figures


@pytest.mark.expensive
def test_sigterm_while_writing_the_report_leaves_nothing_behind(tiny, capsys, monkeypatch) -> None:
    import os
    import signal
    import subprocess
    import sys

    from safe_nav.cli import EXIT_SIGTERM
    from verifier.report import SafetyReport

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = tiny / f".verify_old.pid{gone.pid}.x1"  # left by a writer killed before: swept
    stale.mkdir()
    live = tiny / f".verify_other.pid{os.getpid()}.x2"  # a live writer's: kept
    live.mkdir()
    save = SafetyReport.save

    def killed_while_saving(self, path, *args, **kwargs):
        save(self, path, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(SafetyReport, "save", killed_while_saving)
    capsys.readouterr()
    assert main(["verify", "--run", str(tiny), *VERIFY, "--gt-starts", "0", "--no-plots"]) == EXIT_SIGTERM
    assert "terminated (SIGTERM)" in capsys.readouterr().err
    left = sorted(p.name for p in tiny.iterdir() if p.name.startswith("."))
    assert left == [live.name]
    assert not list(tiny.glob("verify_*"))  # no half-written report either


def test_a_read_only_run_folder_is_refused_before_the_verification(tiny, monkeypatch, cli_error) -> None:
    import os

    import safe_nav.runs as runs

    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(tiny) else real(p, mode))
    monkeypatch.setattr(runs, "verify_policy", lambda *a, **k: pytest.fail("verified before refusing"))
    cli_error(["verify", "--run", str(tiny), *VERIFY, "--gt-starts", "0"], "not writable")


@pytest.mark.expensive
def test_verify_says_which_policy_file_it_verified(tiny, tmp_path, monkeypatch, capsys) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    shutil.copy(tiny / "policy_ep1.zip", cwd / "policy_ep3.zip")  # another policy under the run's name
    monkeypatch.chdir(cwd)
    assert main(["verify", "--run", str(tiny.resolve()), *VERIFY, "--gt-starts", "0", "--no-plots"]) == 0
    assert f"verifying the policy file {(tiny / 'policy_ep3.zip').resolve()}" in capsys.readouterr().err


# ------------------------------------------------------------------ 6. clear errors
def test_action_rescale_takes_a_negative_low_as_the_readme_writes_it() -> None:
    from safe_nav.cli import build_parser, join_negative_values

    parser = build_parser()
    for argv in (["--action-rescale", "-1,1"], ["--action-rescale=-1,1"]):
        args = parser.parse_args(join_negative_values(["verify", "--run", "R", *argv]))
        assert args.action_rescale == (-1.0, 1.0)


def test_action_rescale_beyond_float32_is_refused_naming_the_option(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["verify", "--run", "R", "--action-rescale=1e39,2e39"])
    assert "--action-rescale" in capsys.readouterr().err


# ------------------------------------------------------------------ 5. physics and controllers that lie
@pytest.mark.parametrize("direction", [(1e300, 0.0), (1e6, 0.0), (0.0, -200.0)])
def test_a_huge_wind_direction_is_refused_as_the_speed_is(direction) -> None:
    import safe_nav_envs  # noqa: F401  (registers the envs)

    with pytest.raises(ValueError, match="wind_direction.*physical range"):
        gym.make("SafeAerialNav-v0", wind_direction=direction)
    gym.make("SafeAerialNav-v0", wind_direction=(3.0, 4.0)).close()  # 0.4 m/s: a strong, real wind


def _onnx(path, nodes, initializers=(), out_cols: int | str = 2):
    """A graph ``obs (batch, 2) -> action (batch, out_cols)`` of ``nodes``, saved to ``path``."""
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 2])
    y = helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", out_cols])
    graph = helper.make_graph(nodes, "g", [x], [y], initializer=list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    path.write_bytes(model.SerializeToString())
    return path


def _const(name, value, dtype):
    from onnx import numpy_helper

    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def _loop(trips_input: str):
    """A Loop node carrying obs through an identity body, ``trips_input`` times."""
    from onnx import TensorProto, helper

    body = helper.make_graph(
        [helper.make_node("Identity", ["c"], ["c_out"]), helper.make_node("Identity", ["v"], ["v_out"])],
        "body", [helper.make_tensor_value_info("i", TensorProto.INT64, []),
                 helper.make_tensor_value_info("c", TensorProto.BOOL, []),
                 helper.make_tensor_value_info("v", TensorProto.FLOAT, ["batch", 2])],
        [helper.make_tensor_value_info("c_out", TensorProto.BOOL, []),
         helper.make_tensor_value_info("v_out", TensorProto.FLOAT, ["batch", 2])])
    return helper.make_node("Loop", [trips_input, "cond", "obs"], ["action"], body=body)


def test_lying_onnx_graphs_are_refused_at_load(tmp_path, monkeypatch) -> None:
    pytest.importorskip("onnxruntime")
    from onnx import helper

    from training import onnx_policy
    from training.policy import load_policy

    def load(path):
        return load_policy(path, ENV)

    cond = _const("cond", True, np.bool_)
    huge = _onnx(tmp_path / "loop.onnx", [_loop("M")], [_const("M", 10**12, np.int64), cond])
    with pytest.raises(ValueError, match=r"loop\.onnx.*Loop node.*iterations"):
        load(huge)
    # a trip count computed from the input: no constant to read, the timed evaluation stops it
    nodes = [helper.make_node("ReduceSum", ["obs"], ["s"], keepdims=0),
             helper.make_node("Mul", ["s", "zero"], ["z"]), helper.make_node("Add", ["z", "big"], ["f"]),
             helper.make_node("Cast", ["f"], ["M"], to=7), _loop("M")]
    hidden = _onnx(tmp_path / "hidden_loop.onnx", nodes,
                   [_const("zero", 0.0, np.float32), _const("big", 1e12, np.float32), cond])
    monkeypatch.setattr(onnx_policy, "PROBE_SECONDS", 0.5)
    with pytest.raises(ValueError, match=r"hidden_loop\.onnx.*took more than 0.5 s"):
        load(hidden)
    zeros = [helper.make_node("ConstantOfShape", ["shape"], ["big"]),
             helper.make_node("Add", ["obs", "big"], ["action"])]
    with pytest.raises(ValueError, match=r"ConstantOfShape.*GiB"):
        load(_onnx(tmp_path / "zeros.onnx", zeros, [_const("shape", [400_000, 100_000], np.int64)]))
    mean = [helper.make_node("ReduceMean", ["obs"], ["m"], axes=[0], keepdims=1),
            helper.make_node("Sub", ["obs", "m"], ["action"])]
    with pytest.raises(ValueError, match=r"mean\.onnx.*depends on the other observations"):
        load(_onnx(tmp_path / "mean.onnx", mean))
    three = [helper.make_node("Concat", ["obs", "one"], ["action"], axis=1)]
    with pytest.raises(ValueError, match=r"three\.onnx.*output has shape \[64, 3\].*\(64, 2\)"):
        load(_onnx(tmp_path / "three.onnx", three, [_const("one", np.ones((64, 1)), np.float32)], out_cols=3))


def test_nan_actions_name_the_file_and_the_state(tmp_path) -> None:
    pytest.importorskip("onnxruntime")
    from onnx import helper

    from training.policy import load_policy

    # sqrt(obs + 1000): finite at the load's random probe, NaN at a state far to the west
    nodes = [helper.make_node("Sub", ["obs", "c"], ["d"]), helper.make_node("Sqrt", ["d"], ["action"])]
    path = _onnx(tmp_path / "sqrt.onnx", nodes, [_const("c", [[-1e3, -1e3]], np.float32)])
    policy = load_policy(path, ENV)
    with pytest.raises(ValueError, match=r"sqrt\.onnx.*not finite.*1 of 2 states.*\[-2000\.0, 0\.0\]"):
        policy(np.array([[0.0, 0.0], [-2000.0, 0.0]]))


# ------------------------------------------------------------------ 4. refuse before work, with an estimate
@pytest.mark.parametrize("extra", [["--grid", "3001"], ["--horizon", "1e7"]])
def test_a_safe_set_that_would_run_for_hours_is_refused_up_front(tiny, cli_error, extra) -> None:
    import time

    t0 = time.perf_counter()
    cli_error(["safe-set", "--run", str(tiny), "--no-plots", *extra], r"would take about .* s .*max_seconds")
    assert time.perf_counter() - t0 < 30
    assert not (tiny / "safe_set").exists()


def test_calibrate_refuses_more_episodes_than_memory_holds(tiny, cli_error) -> None:
    import tracemalloc

    tracemalloc.start()
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--episodes", "2000000000"],
              r"2000000000 episodes .* would need about .* fewer episodes")
    assert tracemalloc.get_traced_memory()[1] < 200 * 2**20  # refused before sampling the starts
    tracemalloc.stop()


def test_verify_refuses_a_search_that_cannot_fit_and_bad_grid_and_horizon_arguments() -> None:
    from tests.helpers import KinematicModel, heading
    from verifier.verification import verify

    env = gym.make(ENV)
    with pytest.raises(ValueError, match=r"search_starts=1000000000 would need about .*fewer search_starts"):
        verify(env, KinematicModel(), heading(0.0), (0.001, 0.001), grid=41, search_starts=10**9)
    for grid in (np.nan, {"n": 41}, 41.7, True):
        with pytest.raises(ValueError, match=r"grid must be a whole number of nodes per axis.*got"):
            verify(env, KinematicModel(), heading(0.0), (0.001, 0.001), grid=grid)
    with pytest.raises(ValueError, match=r"horizon = 1e-09 s is shorter than one step"):
        verify(env, KinematicModel(), heading(0.0), (0.001, 0.001), grid=41, horizon=1e-9)


def test_an_env_with_more_obstacles_than_a_report_holds_is_refused_before_solving() -> None:
    import dataclasses
    import time

    from safe_nav_envs.geometry import LAND_GEOMETRY, Box
    from tests.helpers import KinematicModel, heading
    from verifier.verification import verify

    boxes = tuple(Box((4.0 + 0.01 * (i % 50), 3.0 + 0.01 * (i // 50)), (0.004, 0.004)) for i in range(1000))
    crowded = dataclasses.replace(LAND_GEOMETRY, obstacles=boxes)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"1000 obstacles.*at most"):
        verify(crowded, KinematicModel(), heading(0.0), (0.001, 0.001), grid=41, with_true_dynamics=False)
    assert time.perf_counter() - t0 < 10


def test_deeply_nested_env_config_and_fifo_statistics_say_what_they_are(tmp_path) -> None:
    import os

    from safe_nav_envs.config import load_env_config
    from training.vecnormalize import load_vecnormalize

    deep = tmp_path / "env.json"
    deep.write_text('{"a": ' + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(ValueError, match=r"env\.json.*nested too deeply"):
        load_env_config(deep)
    fifo = tmp_path / "stats.npz"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"stats\.npz.*FIFO"):
        load_vecnormalize(fifo)


def test_vecnormalize_with_zero_variance_and_epsilon_is_refused_naming_the_file(tmp_path) -> None:
    from training.vecnormalize import load_vecnormalize

    path = tmp_path / "stats.npz"
    np.savez(path, mean=np.zeros(2), var=np.array([1.0, 0.0]), clip_obs=10.0, epsilon=0.0)
    with pytest.raises(ValueError, match=r"stats\.npz.*variance is 0 at \[1\] and epsilon is 0"):
        load_vecnormalize(path)


@pytest.mark.expensive
def test_json_to_a_closed_stdout_exits_non_zero(tiny, monkeypatch, capsys) -> None:
    import sys

    monkeypatch.setattr(sys, "stdout", None)  # what Python gives a process started with stdout closed
    code = main(["verify", "--run", str(tiny), *VERIFY, "--gt-starts", "0", "--no-plots", "--json"])
    monkeypatch.undo()
    assert code == 1
    assert "JSON summary could not be written" in capsys.readouterr().err


def test_a_transposed_policy_output_is_named_as_such() -> None:
    from verifier.closed_loop import policy_actions

    states = np.zeros((4096, 2))
    expected = r"shape \(2, 4096\) for 4096 states, expected \(4096, m\).*transpose"
    with pytest.raises(ValueError, match=expected):
        policy_actions(lambda s: np.zeros((2, len(s))), states)


def test_a_verification_slow_for_its_horizon_blames_the_horizon_not_the_grid() -> None:
    from tests.helpers import KinematicModel, heading
    from verifier.levelset.solver import GridTooLargeError
    from verifier.verification import verify

    env = gym.make(ENV, max_episode_steps=10**6)
    with pytest.raises(GridTooLargeError, match=r"horizon T = 100000 s .*shorten it"):
        verify(env, KinematicModel(), heading(0.0), (0.001, 0.001), grid=41)
