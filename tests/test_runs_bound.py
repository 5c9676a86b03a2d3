"""The default bound of the run-folder API and the CLI: closed-loop calibrated, named with its coverage."""

import json
import warnings
from types import SimpleNamespace

import pytest

from safe_nav.report_text import bound_rows
from safe_nav.runs import load_run, resolve_bound
from tests.helpers import tiny_mbrl_run


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.expensive
@pytest.mark.parametrize("ensemble, kind", [(2, "local"), (1, "conformal")])
def test_calibrated_bound_is_made_from_closed_loop_episodes(tmp_path, ensemble: int, kind: str) -> None:
    folder = tiny_mbrl_run(tmp_path / "run", ensemble)
    with load_run(folder) as run:
        path = run.path / "policy_ep3.zip"
        bound, got, file = resolve_bound(run, path)
        assert got == kind and bound.kind == kind and bound.source == "closed-loop"
        assert file.name == "error_bound_policy_ep3.json"
        payload = json.loads(file.read_text())
        assert payload["policy_sha256"] and bound.coverage["step_coverage"] > 0.0
        # again: the file is reused, not recalibrated
        stamp = file.stat().st_mtime_ns
        assert resolve_bound(run, path)[2].stat().st_mtime_ns == stamp
        # another policy under the same name: its bound is calibrated again
        path.write_bytes((run.path / "policy_ep1.zip").read_bytes())
        resolve_bound(run, path)
        assert json.loads(file.read_text())["policy_sha256"] != payload["policy_sha256"]
        # the paper's bound stays available, from the validation split
        b3, k3, f3 = resolve_bound(run, path, "3sigma", "validation")
        assert (k3, f3.name, b3.source) == ("3sigma", "error_bound.json", "validation")
        with pytest.raises(ValueError, match="closed-loop data"):
            resolve_bound(run, path, "calibrated", "validation")


def _report(verdict: str, step_coverage: float | None, gt: bool = True, route: str | None = None):
    cov = None if step_coverage is None else {"step_coverage": step_coverage, "episode_coverage": 0.5,
                                              "episodes": 60}
    truth = {"starts": 2000, "coverage": cov} if gt and cov else None
    bound = {"source": "closed-loop", "coverage": None if gt else cov}
    routes = {} if route is None else {route: {"clearance": 0.117, "band": 0.0812}}
    return SimpleNamespace(verdict=verdict, bound_kind="local", bound=bound, ground_truth=truth,
                           routes=routes, route=route)


def test_summary_names_the_bound_and_a_safe_verdict_says_when_it_does_not_cover() -> None:
    (first, v), (name, line) = bound_rows(_report("safe", 0.99))
    assert first.startswith("verdict") and v == "safe" and name == "bound"
    assert line == ("local (closed-loop); held-out coverage: 0.990 of steps and 0.500 of whole episodes "
                    "within the bound (2000 G.T. episodes)")
    v = bound_rows(_report("safe", 0.716))[0][1]
    assert v.startswith("safe (but the bound covers only 0.716 of held-out steps, below 0.95")
    assert bound_rows(_report("inconclusive", 0.716))[0][1] == "inconclusive"
    # without a ground truth: the calibration's held-out episodes
    assert "(60 held-out calibration episodes)" in bound_rows(_report("safe", 0.97, gt=False))[1][1]
    assert "not measured" in bound_rows(_report("safe", None))[0][1]
    # a verdict proved by a route keeps the caveat after the route
    v = bound_rows(_report("safe", 0.716, route="brt"))[0][1]
    assert v == ("safe by the BRT route (clearance 0.1170 m > band 0.0812 m) (but the bound covers only "
                 "0.716 of held-out steps, below 0.95: safe for the learnt model, not shown for the true "
                 "system)")
    assert bound_rows(_report("safe", 0.972, route="brt"))[0][1] == (
        "safe by the BRT route (clearance 0.1170 m > band 0.0812 m)")
    assert "not measured" in bound_rows(_report("safe", None, route="frt"))[0][1]
