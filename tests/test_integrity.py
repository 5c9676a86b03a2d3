"""Issue 20: nothing a user saved is lost, reports that do not hold together are refused, bad inputs
are bounded and end in clear errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import gymnasium as gym
import pytest

import safe_nav_envs  # noqa: F401 (registers the envs)
from safe_nav.cli import main


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (relative paths)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def land_run(tmp_path_factory) -> Path:
    """A run folder with 200 collected transitions and a small model (no policy)."""
    run = tmp_path_factory.mktemp("integrity") / "run"
    assert main(["train-model", "--env", "SafeLandNav-v0", "--samples", "200", "--out", str(run),
                 "--hidden", "16", "--ensemble", "1", "--no-progress"]) == 0
    return run


# ------------------------------------------------------------------------------------------ data loss
@pytest.mark.expensive
def test_train_model_never_replaces_a_smaller_data_file(tmp_path, capsys) -> None:
    run = tmp_path / "D"
    assert main(["collect", "--env", "SafeLandNav-v0", "--samples", "120", "--out", str(run),
                 "--no-progress"]) == 0
    before = digests(run)
    capsys.readouterr()
    assert main(["train-model", "--out", str(run), "--env", "SafeLandNav-v0", "--hidden", "8",
                 "--ensemble", "1", "--no-progress"]) == 0
    err = capsys.readouterr()
    assert "holds 120 transitions, fewer than --samples 1000" in err.err
    assert "120 samples" in err.out  # trained on what is there
    after = digests(run)
    assert {k: after[k] for k in before} == before  # data.npz and env_config.json are unchanged


@pytest.mark.expensive
def test_a_failing_safe_set_leaves_the_old_folder_as_it_was(land_run, tmp_path, capsys) -> None:
    from training.error_bound import load as load_bound
    from training.model import LearnedModel
    from verifier.verification import verify

    assert main(["safe-set", "--run", str(land_run), "--grid", "21", "--horizon", "0.5"]) == 0
    folder = land_run / "safe_set"
    before = digests(folder)
    assert "value.png" in before and "safe_set.npz" in before

    env = gym.make("SafeLandNav-v0")
    model = LearnedModel.load(land_run / "model.pt")
    report = verify(env, model, lambda s: s[:, :2] * 0.0, load_bound(land_run / "error_bound.json"), grid=25,
                    horizon=0.5, with_true_dynamics=False)
    report.save(tmp_path / "report.json")
    capsys.readouterr()
    assert main(["safe-set", "--run", str(land_run), "--grid", "21", "--horizon", "0.5", "--report",
                 str(tmp_path / "report.json")]) == 1
    assert "different grids" in capsys.readouterr().err
    assert digests(folder) == before
    assert sorted(p.name for p in land_run.iterdir() if p.name.startswith(".")) == []  # no leftovers

    # a --no-plots rerun replaces the folder whole: no stale figures beside the new S*
    assert main(["safe-set", "--run", str(land_run), "--grid", "23", "--horizon", "0.5", "--no-plots"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["safe_set.json", "safe_set.npz"]


def test_concurrent_swaps_of_one_folder_never_fail(tmp_path) -> None:
    import threading

    from safe_nav_core.io import folder_swap

    out = tmp_path / "report"
    errors: list[BaseException] = []

    def write(k: int) -> None:
        try:
            for i in range(20):
                with folder_swap(out) as tmp:
                    (tmp / "a.txt").write_text(f"{k} {i}")
                    (tmp / "b.txt").write_text(f"{k} {i}")
        except BaseException as err:
            errors.append(err)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert (out / "a.txt").read_text() == (out / "b.txt").read_text()  # never a mix of two writers
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_a_folder_filled_in_steps_keeps_the_other_files_and_a_failing_step_changes_nothing(tmp_path) -> None:
    from safe_nav_core.io import folder_swap, move_in

    out = tmp_path / "verify"
    with folder_swap(out) as tmp:
        (tmp / "first.txt").write_text("first step")
        (tmp / "mine.txt").write_text("old")
    before = digests(out)
    with pytest.raises(RuntimeError), folder_swap(out, carry=["first.txt"]) as tmp:
        (tmp / "mine.txt").write_text("half")
        raise RuntimeError("interrupted")
    assert digests(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["verify"]
    with folder_swap(out, carry=["first.txt"]) as tmp:
        (tmp / "mine.txt").write_text("new")
    assert (out / "first.txt").read_text() == "first step" and (out / "mine.txt").read_text() == "new"

    run = tmp_path / "run"  # a folder filled beside other writers: only the moved entries change
    (run / "report").mkdir(parents=True)
    (run / "report" / "r.json").write_text("another stage's")
    (run / "a.txt").write_text("old a")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    for name in ("a.txt", "b.txt", ".stamp.json"):
        (scratch / name).write_text(f"new {name}")
    moved = move_in(scratch, run, last=[".stamp.json"])
    assert [p.name for p in moved] == ["a.txt", "b.txt", ".stamp.json"]  # the record after what it records
    assert (run / "a.txt").read_text() == "new a.txt" and (run / "report" / "r.json").is_file()
    assert list(scratch.iterdir()) == []


def _tiny_plan() -> tuple:
    """The quick land plan cut to about ten seconds: one small model, one checkpoint after one episode, a
    closed-loop variant (so a calibrate stage), a 25^2 grid, the safe set and the figures."""
    from dataclasses import replace

    from safe_nav.reproduction import LAND, ReproduceConfig
    from safe_nav.reproduction.plan import Variant

    config = ReproduceConfig.create([LAND], quick=True, progress=False)
    plan = replace(config.plans[0], samples=(200,), episodes=(1,), grid=25, gt_starts=40, model_epochs=5,
                   model_ensemble=2, baselines=(), variants=(Variant("local", "closed_loop"),),
                   calibration_episodes=30, safe_set_grid=25, adversarial_sequences=2,
                   policy_learning_starts=50)
    return config, plan


@pytest.fixture(scope="module")
def tiny_reproduce(tmp_path_factory) -> tuple:
    """A tiny reproduce plan, run once: ``(config, out)``."""
    from dataclasses import replace

    import torch

    from safe_nav.reproduction import reproduce

    torch.set_num_threads(1)
    config, plan = _tiny_plan()
    config = replace(config, out=tmp_path_factory.mktemp("tiny_reproduce"), plans=(plan,))
    assert not reproduce(config).all_cached
    return config, Path(config.out)


def _leftovers(out: Path) -> list[str]:
    """Hidden entries under ``out`` that are not stamps: the fresh folders of an unfinished write."""
    return sorted(str(p.relative_to(out)) for p in out.rglob(".*") if not p.name.endswith(".stamp.json"))


def _failing(stages: list, suffix: str, error: BaseException) -> list:
    """``stages`` with the one whose name ends with ``suffix`` made to rerun (a changed config, as after a
    changed setting or source), write all its outputs and a stray file, then raise ``error`` (a crash, or
    an interrupt, after a part of its work)."""
    for stage in stages:
        if stage.name.endswith(suffix):
            run = stage.run

            def broken(out: Path, run=run) -> dict:
                run(out)
                (out / "half_written.tmp").write_text("partial")
                raise error

            stage.run, stage.config = broken, {**stage.config, "changed": True}
    return stages


@pytest.mark.expensive
@pytest.mark.parametrize("stage, error", [
    ("/data", KeyboardInterrupt()),  # the model folder, which other stages fill beside it
    ("/model", RuntimeError("crash")),
    ("/policy", KeyboardInterrupt()),
    ("/verify_ep1", RuntimeError("crash")),  # a folder of two stages, one after the other
    ("/ground_truth_ep1_local_closedloop", KeyboardInterrupt()),
    ("/safe_set", RuntimeError("crash")),  # folders of their own
    ("/figures", KeyboardInterrupt()),
])
def test_a_failing_reproduce_stage_leaves_every_folder_as_it_was(tiny_reproduce, monkeypatch, stage,
                                                                 error) -> None:
    from safe_nav.reproduction import pipeline, reproduce

    config, out = tiny_reproduce
    before = digests(out)
    build = pipeline.build_stages
    monkeypatch.setattr(pipeline, "build_stages", lambda c: _failing(build(c), stage, error))
    with pytest.raises(type(error)):
        reproduce(config)
    assert digests(out) == before  # the old outputs and stamps, byte for byte
    assert _leftovers(out) == []
    monkeypatch.setattr(pipeline, "build_stages", build)
    assert reproduce(config).all_cached  # the old folders are still whole: nothing to redo


@pytest.mark.expensive
def test_a_failing_tables_write_leaves_the_old_tables(tiny_reproduce, monkeypatch) -> None:
    from safe_nav.reproduction import reproduce, tables

    config, out = tiny_reproduce
    before = digests(out / "tables")
    write = tables.write_table
    calls = []

    def second_fails(stem, rows, columns):
        calls.append(stem)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return write(stem, rows, columns)

    monkeypatch.setattr(tables, "write_table", second_fails)
    with pytest.raises(OSError):
        reproduce(config)
    assert digests(out / "tables") == before and _leftovers(out) == []


@pytest.mark.expensive
def test_a_rerun_stage_replaces_only_what_it_owns(tiny_reproduce) -> None:
    from safe_nav.reproduction import LAND, reproduce

    config, out = tiny_reproduce
    figures, verify = out / LAND / "figures", out / LAND / "model_200" / "verify_ep1"
    (figures / "frt_grid.png").unlink()  # the figures stage reruns: its folder is written whole
    (figures / "stale.png").write_bytes(b"of an older plan")
    (verify / "ground_truth.npz").unlink()  # the ground truth reruns: the verification's files stay
    kept = {k: v for k, v in digests(verify).items() if "verif" in k}  # the verify stage's files
    redo = {s.name for s in reproduce(config).stages if not s.cached}
    assert redo == {f"{LAND}/figures", f"{LAND}/model_200/ground_truth_ep1"}
    assert not (figures / "stale.png").exists() and (figures / "frt_grid.png").is_file()
    assert len(kept) == 3 and {k: v for k, v in digests(verify).items() if k in kept} == kept
    assert _leftovers(out) == []


@pytest.mark.expensive
def test_a_failing_sweep_point_leaves_its_folder_and_the_summary(tiny_reproduce, tmp_path, monkeypatch
                                                                 ) -> None:
    from dataclasses import replace

    import safe_nav.reproduction.sweep as sweep
    from safe_nav.reproduction import LAND

    _, out = tiny_reproduce
    run = out / LAND / "model_200"
    config = sweep.SweepConfig(out=tmp_path / "sweep", runs=(run,), episodes=(1,), grids=(25,), gt_starts=20)
    sweep.run_sweep(config)
    point = tmp_path / "sweep" / "runs" / "00-model_200" / "policy_ep1_grid25"
    assert (point / "report.json").is_file()
    before, run_before = digests(tmp_path / "sweep"), digests(run)

    make = sweep.run_verify_stage
    monkeypatch.setattr(sweep, "run_verify_stage",
                        lambda *a, **k: _failing([make(*a, **k)], "", RuntimeError("crash"))[0])
    with pytest.raises(RuntimeError, match="crash"):
        sweep.run_sweep(replace(config, gt_starts=30))
    assert digests(tmp_path / "sweep") == before and _leftovers(tmp_path / "sweep") == []
    assert digests(run) == run_before  # a sweep only reads the run folder



# ------------------------------------------------------------------------------ report consistency
class _Kinematic:
    """Delta s = dt * v * (cos psi, sin psi): the nominal land kinematics."""

    def __init__(self) -> None:
        from safe_nav_envs.geometry import LAND_GEOMETRY

        self.dt = LAND_GEOMETRY.dt

    def predict(self, states, actions):
        import numpy as np

        v, psi = actions[:, 0], actions[:, 1]
        return self.dt * np.stack([v * np.cos(psi), v * np.sin(psi)], axis=-1)


def _east(states):
    import numpy as np

    return np.tile([1.0, 0.0], (len(states), 1))


@pytest.fixture(scope="module")
def unsafe_report(tmp_path_factory) -> Path:
    """A real "unsafe" report (driving east into obstacle 2), saved."""
    from safe_nav_envs.geometry import LAND_GEOMETRY
    from verifier.verification import verify

    report = verify(LAND_GEOMETRY, _Kinematic(), _east, (0.0, 0.0), grid=41, horizon=5.0,
                    true_step=lambda s, a: s + _Kinematic().predict(s, a))
    assert report.verdict == "unsafe" and report.counterexample is not None and report.safe_fraction < 1
    return report.save(tmp_path_factory.mktemp("reports") / "report.json")


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copy(src, dst / src.name)
    shutil.copy(src.with_suffix(".npz"), dst / src.with_suffix(".npz").name)
    return dst / src.name


def _edit_json(path: Path, **changes) -> None:
    import json

    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def test_a_verdict_edited_to_safe_is_refused(unsafe_report, tmp_path) -> None:
    from verifier.report import SafetyReport

    assert SafetyReport.load(unsafe_report).verdict == "unsafe"
    path = _copy(unsafe_report, tmp_path)
    _edit_json(path, verdict="safe")
    with pytest.raises(ValueError, match=rf"{path}: consistency check 'verdict' failed.*counterexample"):
        SafetyReport.load(path)
    _edit_json(path, verdict="safe", counterexample=None, self_checks=[], reasons=[])  # S_unsafe remains
    with pytest.raises(ValueError, match="consistency check 'verdict' failed.*S_unsafe is not empty"):
        SafetyReport.load(path)


def test_edited_arrays_are_refused(unsafe_report, tmp_path) -> None:
    import json

    import numpy as np

    from verifier.report import SafetyReport
    from verifier.report_checks import DIGEST_KEY, array_manifest

    path = _copy(unsafe_report, tmp_path)
    good = SafetyReport.load(path)
    values = dict(good.values)
    values["brt_union"] = np.abs(values["brt_union"]) + 1.0  # no BRT: every S0 node safe
    values["brt_obstacle2"] = values["brt_union"]
    np.savez_compressed(path.with_suffix(".npz"), **values)
    with pytest.raises(ValueError, match="consistency check 'array digests' failed: array 'brt_obstacle2'"):
        SafetyReport.load(path)
    # the digests rewritten too: the claim no longer follows from the arrays
    data = json.loads(path.read_text())
    data[DIGEST_KEY] = array_manifest(values)
    path.write_text(json.dumps(data))
    match = r"check 'safe_fraction' failed: the report states .* its arrays put (\d+) of \1 S0 nodes"
    with pytest.raises(ValueError, match=match):
        SafetyReport.load(path)
    # an extra (huge) array is never read, and is refused
    np.savez_compressed(path.with_suffix(".npz"), **good.values, extra=np.zeros((3, 3)))
    _edit_json(path, **{DIGEST_KEY: array_manifest(good.values)})
    with pytest.raises(ValueError, match=r"holds arrays the report does not record: \['extra'\]"):
        SafetyReport.load(path)
    np.savez_compressed(path.with_suffix(".npz"), **good.values)
    _edit_json(path, grid_lo=[good.grid_hi[0] + 1.0, good.grid_lo[1]])
    with pytest.raises(ValueError, match="consistency check 'grid bounds' failed"):
        SafetyReport.load(path)
    _edit_json(path, grid_lo=good.grid_lo)
    data = json.loads(path.read_text())
    del data[DIGEST_KEY]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="records no digests"):
        SafetyReport.load(path)


@pytest.mark.expensive
def test_an_edited_safe_set_report_is_refused(tmp_path) -> None:
    from training.analytic import NominalModel
    from verifier.maximal_safe_set import SafeSetReport, safe_set

    env = gym.make("SafeLandNav-v0")
    rep = safe_set(env, NominalModel(env_id="SafeLandNav-v0"), (0.01, 0.01), grid=21, horizon=0.5)
    path = rep.save(tmp_path / "safe_set.json")
    assert SafeSetReport.load(path).s0_fraction == rep.s0_fraction
    _edit_json(path, s_star_fraction=min(1.0, rep.s_star_fraction + 0.1))
    with pytest.raises(ValueError, match=f"{path}: consistency check 's_star_fraction' failed"):
        SafeSetReport.load(path)


# ------------------------------------------------------------------------------------------ crashes
@pytest.mark.parametrize(("change", "error", "match"), [
    ({"solver": {"cfl": 0.5}}, TypeError, "solver must be a SolverSettings, got dict"),
    ({"model": None}, TypeError, "model must be a dynamics model"),
    ({"error_bound": "abc"}, TypeError, "error_bound must be an ErrorBound .* got 'abc'"),
    ({"error_bound": [[0.1, 0.1]]}, ValueError, "error_bound must be one number or one per state dimension"),
    ({"max_seconds": -1}, ValueError, "max_seconds must be"),
])
def test_verify_names_a_bad_argument(change, error, match) -> None:
    from safe_nav_envs.geometry import LAND_GEOMETRY
    from verifier.verification import verify

    args = {"model": _Kinematic(), "policy": _east, "error_bound": (0.01, 0.01)} | change
    with pytest.raises(error, match=f"verify\\(\\): {match}"):
        verify(LAND_GEOMETRY, grid=21, horizon=0.5, **args)


@pytest.mark.parametrize(("change", "match"), [
    ({"cfl": 0}, r"cfl must be a number in \(0, 1\]"),
    ({"cfl": float("nan")}, "cfl must be"),
    ({"threads": 0}, "threads must be None or a positive integer"),
    ({"scheme": "weno7"}, "unknown scheme"),
])
def test_solver_settings_name_a_bad_setting(change, match) -> None:
    from verifier import SolverSettings

    with pytest.raises(ValueError, match=match):
        SolverSettings(**change)


# ------------------------------------------------------------------------------ bounded work
def _deflated(head: bytes, zero_mib: int) -> tuple[bytes, int, int]:
    """A raw deflate stream of ``head`` then ``zero_mib`` MiB of zeros, its CRC and size: the zeros are
    one independently flushed 1 MiB block repeated, so a gigabyte bomb is built in milliseconds."""
    import zlib

    zeros = bytes(2**20)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    data = [c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)]
    b = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = b.compress(zeros) + b.flush(zlib.Z_FULL_FLUSH)
    data += [block] * zero_mib
    data.append(zlib.compressobj(9, zlib.DEFLATED, -15).flush())  # the final (empty) block
    crc = zlib.crc32(head)
    for _ in range(zero_mib):
        crc = zlib.crc32(zeros, crc)
    return b"".join(data), crc, len(head) + zero_mib * 2**20


def _write_zip(path: Path, members: list[tuple[str, bytes, int]]) -> Path:
    """A zip of deflated members ``(name, head, zero MiB)`` (sizes under 4 GiB: no zip64 records)."""
    import struct

    local, central = bytearray(), bytearray()
    for name, head, zero_mib in members:
        data, crc, size = _deflated(head, zero_mib)
        raw = name.encode()
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, 8, 0, 0x21, crc, len(data), size,
                               len(raw), 0, 0, 0, 0, 0, len(local)) + raw
        local += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0x21, crc, len(data), size, len(raw), 0)
        local += raw + data
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central), len(local), 0)
    path.write_bytes(bytes(local + central + end))
    return path


CAPPED = """
import json, resource, sys, time
import numpy, torch, gymnasium, stable_baselines3  # the imports' own memory is not capped
import safe_nav_envs, training.policy, training.model, verifier.verification, safe_nav.runs
{setup}
vm = next(int(x.split()[1]) for x in open("/proc/self/status") if x.startswith("VmSize:")) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + {extra}, vm + {extra}))
t = time.perf_counter()
try:
{call}
    out = "no error"
except BaseException as err:  # MemoryError included
    out = type(err).__name__ + ": " + str(err)
print(json.dumps({{"error": out, "seconds": time.perf_counter() - t}}))
"""


def _capped(call: str, extra: int = 512 * 2**20, setup: str = "") -> dict:
    """Run ``call`` (indented code) in a fresh interpreter whose address space may grow by ``extra``
    bytes only past the imports and ``setup`` (a warm-up, untimed); returns its error line and seconds."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    code = CAPPED.format(extra=extra, call=call, setup=setup)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                          cwd=root)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory) -> Path:
    """An untrained SAC of the land task with a small net, saved by SB3."""
    from stable_baselines3 import SAC

    from training.analytic import NominalModel
    from training.envs import env_spec
    from training.model_env import LearnedModelVecEnv

    vec = LearnedModelVecEnv(NominalModel(), 1, env_spec("SafeLandNav-v0"), seed=0)
    model = SAC("MlpPolicy", vec, buffer_size=100, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu")
    path = tmp_path_factory.mktemp("sac") / "sac.zip"
    model.save(path)
    return path


def _members(src: Path, replace: dict[str, tuple[bytes, int]]) -> list[tuple[str, bytes, int]]:
    import zipfile

    with zipfile.ZipFile(src) as z:
        return [(n, *replace.get(n, (z.read(n), 0))) for n in z.namelist()]


@pytest.mark.expensive
@pytest.mark.filterwarnings("ignore")
def test_a_policy_zip_bomb_is_refused_before_it_inflates(sac_zip, tmp_path) -> None:
    bomb = _write_zip(tmp_path / "bomb.zip", _members(sac_zip, {"policy.pth": (b"", 1536)}))
    assert bomb.stat().st_size < 3 * 2**20  # 1.5 GiB inside
    warm = f"training.policy.load_policy({str(sac_zip)!r}, 'SafeLandNav-v0')  # SB3's lazy imports, the env"
    got = _capped(f"    training.policy.load_policy({str(bomb)!r}, 'SafeLandNav-v0')", setup=warm)
    assert "member 'policy.pth' of the SB3 model zip would inflate to 1.5 GiB" in got["error"], got
    assert str(bomb) in got["error"] and got["seconds"] < 10


@pytest.mark.expensive
@pytest.mark.filterwarnings("ignore")
def test_a_policy_zip_bomb_is_refused_on_the_trusted_path_too(sac_zip, tmp_path) -> None:
    # 2000 MiB of zeros: more than the 1.55 GiB that the largest accepted net, its optimiser and data need
    bomb = _write_zip(tmp_path / "bomb.zip", _members(sac_zip, {"policy.pth": (b"", 2000)}))
    warm = f"training.policy.load_policy({str(sac_zip)!r}, 'SafeLandNav-v0', trusted=True)"
    call = f"    training.policy.load_policy({str(bomb)!r}, 'SafeLandNav-v0', trusted=True)"
    got = _capped(call, setup=warm)
    assert "the SB3 model zip would inflate to 2.0 GiB" in got["error"], got
    assert "even with trusted=True" in got["error"] and str(bomb) in got["error"] and got["seconds"] < 10


@pytest.mark.filterwarnings("ignore")
def test_policy_weights_larger_than_the_net_are_refused_unread(sac_zip, tmp_path) -> None:
    import io
    import zipfile

    import torch

    from training.policy import load_policy

    assert load_policy(sac_zip, "SafeLandNav-v0") is not None
    with zipfile.ZipFile(sac_zip) as z:
        state = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    state["actor.mu.weight"] = torch.zeros(2**22)  # a 16 MiB tensor where 2 x 16 floats belong
    buf = io.BytesIO()
    torch.save(state, buf)
    path = _write_zip(tmp_path / "big.zip", _members(sac_zip, {"policy.pth": (buf.getvalue(), 0)}))
    match = r"member 'policy.pth' of the SB3 model zip would inflate to 16\.\d MiB, more than the \d+\.\d KiB"
    with pytest.raises(ValueError, match=rf"{path}: {match} its expected contents need"):
        load_policy(path, "SafeLandNav-v0")


@pytest.mark.expensive
def test_a_report_npz_bomb_is_never_read(unsafe_report, tmp_path) -> None:
    import numpy as np

    path = _copy(unsafe_report, tmp_path)
    npz = path.with_suffix(".npz")
    header = io_header((12000, 12000))
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    real = [(f"{k}.npy", _npy(v), 0) for k, v in arrays.items()]
    _write_zip(npz, [*real, ("extra.npy", header, 1098)])  # an extra 12000^2 float array
    assert npz.stat().st_size < 3 * 2**20
    got = _capped(f"    verifier.report.SafetyReport.load({str(path)!r})")
    assert "holds arrays the report does not record: ['extra']" in got["error"] and got["seconds"] < 10, got
    # an expected array whose member would inflate past the grid's size
    _write_zip(npz, [*[m for m in real if m[0] != "brt_union.npy"], ("brt_union.npy", header, 1098)])
    got = _capped(f"    verifier.report.SafetyReport.load({str(path)!r})")
    assert "member 'brt_union.npy' of the report array file would inflate to 1.1 GiB" in got["error"], got
    assert got["seconds"] < 10


def io_header(shape: tuple[int, ...]) -> bytes:
    """The .npy header of a float64 array of ``shape``."""
    import io

    import numpy as np

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _npy(arr) -> bytes:
    import io

    import numpy as np

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


@pytest.mark.expensive
def test_a_huge_ground_truth_is_refused_before_the_verification(land_run, tmp_path, cli_error) -> None:
    got = _capped(f"    safe_nav.runs.verify_run({str(land_run)!r}, 'policy_ep600.zip', gt_starts=10**9)")
    assert "the ground truth from gt_starts=1000000000 starts would need about" in got["error"], got
    assert "lower --gt-starts" in got["error"] and got["seconds"] < 10
    out = tmp_path / "never"
    cli_error(["run", "SafeLandNav-v0", "--gt-starts", "1000000000", "--out", str(out)], "would need about")
    assert not out.exists()  # refused before any training


def test_env_dynamics_parameters_are_physical() -> None:
    for env_id, kw, match in (("SafeLandNav-v0", {"drift_speed": 1e7}, r"drift_speed = 10000000.0 is outside "
                                                                     r"its physical range \[0, 10\] m/s"),
                              ("SafeAerialNav-v0", {"wind_speed": 1e9}, "wind_speed"),
                              ("SafeLandNav-v0", {"arena_lo": [-1e300, -1e300]}, r"arena_lo .* beyond"),
                              ("SafeLandNav-v0", {"max_episode_steps": True}, "must be an integer")):
        with pytest.raises(ValueError, match=match):
            gym.make(env_id, **kw)


def test_the_time_estimate_follows_the_true_fields_speed() -> None:
    import numpy as np

    from safe_nav_envs.geometry import LAND_GEOMETRY
    from verifier.levelset.solver import GridTooLargeError
    from verifier.verification import verify

    fast = gym.make("SafeLandNav-v0", drift_speed=10.0)  # the learnt model knows nothing of the drift
    kw = {"grid": 61, "horizon": 2.0}
    with pytest.raises(GridTooLargeError, match=r"would take about .* the env's true dynamics move at up to "
                                                r"1\d m/s"):
        verify(fast, _Kinematic(), _east, (0.01, 0.01), max_seconds=0.1, **kw)
    # the same model without the drift's true field is estimated far cheaper, and runs
    report = verify(fast, _Kinematic(), _east, (0.01, 0.01), with_true_dynamics=False, max_seconds=0.1, **kw)
    assert report.executed["estimated_seconds"] < 0.1
    with pytest.raises(GridTooLargeError, match="the bound, not the grid, is what is wrong"):
        verify(LAND_GEOMETRY, _Kinematic(), _east, (1e3, 1e3), max_seconds=60.0, **kw)
    assert np.isfinite(report.margin)


# ------------------------------------------------------------------ silently wrong -> clear errors
def test_env_configuration_mistakes_are_refused() -> None:
    import numpy as np

    with pytest.raises(ValueError, match="the goal overlaps S0"):
        gym.make("SafeLandNav-v0", goal={"type": "ball", "center": [0.0, 0.0], "radius": 0.3})
    env = gym.make("SafeLandNav-v0").unwrapped
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['intial_state'\]"):
        env.reset(options={"intial_state": [0.0, 0.0]})
    env.reset(options={"reset_mask": None})  # what the vector envs pass along
    with pytest.raises(ValueError, match="true_step: states must be finite"):
        env.true_step(np.array([[np.nan, 0.0]]), np.array([[1.0, 0.0]]))


def test_collect_refuses_a_bad_noise(capsys) -> None:
    for noise in ("-1", "nan"):
        with pytest.raises(SystemExit):
            main(["collect", "--policy", "p.zip", "--noise", noise])
        assert "expected a finite number >= 0" in capsys.readouterr().err


def test_data_of_another_action_box_is_refused(tmp_path, cli_error) -> None:
    import numpy as np

    from training.data import collect_random

    run = tmp_path / "D"
    data = collect_random("SafeLandNav-v0", 60, 0, progress=False)
    data.actions[5] = [7.0, 0.0]  # v = 7 m/s: the box is [0, 1]
    data.save(run / "data.npz")
    before = digests(run)
    cli_error(["train-model", "--env", "SafeLandNav-v0", "--samples", "60", "--out", str(run)],
              r"1 of 60 actions lie outside SafeLandNav-v0's action box .* \(first \[7.0, 0.0\]\)")
    data.actions = np.asarray(data.actions)[:, :1]
    data.save(run / "data.npz")
    cli_error(["train-model", "--env", "SafeLandNav-v0", "--samples", "60", "--out", str(run)],
              r"its actions have 1 column\(s\) but SafeLandNav-v0 takes 2")
    assert before.keys() <= digests(run).keys()


def test_sweep_files_that_would_misbehave_are_refused(land_run, tmp_path) -> None:
    from safe_nav.reproduction.sweep import SweepConfig

    cases = ((f"runs: [{land_run}]\nout: {land_run}\n", "is \\(or lies inside\\) the run folder"),
             (f"runs: [{land_run}]\nout: {land_run / 'sweep'}\n", "lies inside\\) the run folder"),
             ("envs: [SafeLandNav-v0]\nsamples: [0]\n", "samples must be a non-empty list of positive"),
             ("envs: [SafeLandNav-v0]\nout: 5\n", "sweep out must be a folder path"))
    for text, match in cases:
        path = tmp_path / "sweep.yaml"
        path.write_text(text)
        with pytest.raises(ValueError, match=f"{path}: .*{match}"):
            SweepConfig.load(path)


def test_links_to_devices_and_fifos_are_named_not_missing(land_run, tmp_path) -> None:
    import os
    import shutil

    from training.envs import run_env_record
    from training.error_bound import load as load_bound
    from training.policy import load_policy

    run = tmp_path / "run"
    shutil.copytree(land_run, run, ignore=shutil.ignore_patterns("safe_set"))
    (run / "env_config.json").unlink()
    os.symlink("/dev/zero", run / "env_config.json")
    with pytest.raises(ValueError, match=r"env_config.json: the env configuration is a device \(it links to "
                                         r"/dev/zero\), not a regular file"):
        run_env_record(run)
    (run / "error_bound.json").unlink()
    os.mkfifo(run / "error_bound.json")
    with pytest.raises(ValueError, match="error_bound.json: the error-bound file is a FIFO"):
        load_bound(run / "error_bound.json")
    os.symlink("/dev/zero", run / "policy.zip")
    with pytest.raises(ValueError, match="policy.zip: the policy file is a device"):
        load_policy(run / "policy.zip")
    with pytest.raises(FileNotFoundError, match="policy file not found"):
        load_policy(run / "absent.zip")


@pytest.mark.filterwarnings("ignore")
def test_nan_weights_and_nan_states_are_named(sac_zip, tmp_path) -> None:
    import io
    import zipfile

    import numpy as np
    import torch

    from training.policy import PolicyLoadRefused, load_policy
    from verifier.closed_loop import policy_actions
    from verifier.shield import SafetyShield

    policy = load_policy(sac_zip, "SafeLandNav-v0")
    with pytest.raises(ValueError, match="the policy's states must be finite"):
        policy(np.array([[np.nan, 0.0]]))
    shield = SafetyShield(gym.make("SafeLandNav-v0"), policy, model=_Kinematic(), error_bound=(0.01, 0.01),
                          grid=21, horizon=0.5)
    with pytest.raises(ValueError, match=r"act\(\): the observation must be finite"):
        shield.act(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"policy returned shape \(3,\) for 3 states, expected \(3, m\)"):
        policy_actions(lambda s: s[:, 0], np.zeros((3, 2)))
    with zipfile.ZipFile(sac_zip) as z:
        state = torch.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    state["actor.mu.weight"] = torch.full_like(state["actor.mu.weight"], float("nan"))
    buf = io.BytesIO()
    torch.save(state, buf)
    path = _write_zip(tmp_path / "nan.zip", _members(sac_zip, {"policy.pth": (buf.getvalue(), 0)}))
    with pytest.raises(PolicyLoadRefused, match=r"nan.zip: its weights hold NaN or inf \(actor.mu.weight\)"):
        load_policy(path, "SafeLandNav-v0")


@pytest.mark.expensive
def test_edited_model_metadata_is_refused(land_run, tmp_path) -> None:
    import torch

    from training.model import LearnedModel

    payload = torch.load(land_run / "model.pt", weights_only=True)
    huge = dict(payload, hidden=[10**10, 16])  # 40 GB of weights declared, 16-wide ones stored
    torch.save(huge, tmp_path / "huge.pt")
    got = _capped(f"    training.model.LearnedModel.load({str(tmp_path / 'huge.pt')!r})")
    assert "exceed the stored weights (widest dimension" in got["error"] and got["seconds"] < 10, got
    edited = dict(payload, env_config={**(payload["env_config"] or {}), "drift_speed": 0.5})
    torch.save(edited, tmp_path / "edited.pt")
    with pytest.raises(ValueError, match="edited.pt: its env configuration does not match the fingerprint"):
        LearnedModel.load(tmp_path / "edited.pt")
    assert LearnedModel.load(land_run / "model.pt").env_id == "SafeLandNav-v0"


@pytest.mark.expensive
def test_a_full_disk_while_saving_a_model_names_the_file_and_keeps_the_old_one(land_run, tmp_path) -> None:
    import shutil
    import subprocess
    import sys

    path = tmp_path / "model.pt"
    shutil.copy(land_run / "model.pt", path)
    before = digests(tmp_path)
    code = ("import resource, signal, sys\n"
            "from training.model import LearnedModel\n"
            f"m = LearnedModel.load({str(path)!r})\n"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))  # every larger write fails\n"
            f"m.save({str(path)!r})\n")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root,
                          env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 1
    assert f"OSError: [Errno 28] cannot write {path}: writing failed" in done.stderr
    assert "is the disk full" in done.stderr and "inline_container" in done.stderr
    assert digests(tmp_path) == before  # the old model, whole; no temporary file left


def test_mbrl_never_replaces_collected_data(tmp_path, cli_error) -> None:
    run = tmp_path / "D"
    env = ["--env", "SafeLandNav-v0", "--out", str(run)]
    assert main(["collect", *env, "--samples", "40", "--no-progress"]) == 0
    before = digests(run)
    cli_error(["mbrl", *env], "already holds data.npz, which mbrl would")
    assert digests(run) == before
