"""What the value function's own adversary adds to a verification: time and findings, side by side.

For hand-made closed loops of known answer (tests/test_routes.py and tests/test_verdicts.py: a land funnel
past obstacle 2's corner, a saddle that rises into obstacle 1, a diverging sliver, the stream that dives
into obstacle 2), ``verify()`` runs alternately with the full counterexample search and with the
value-guided stage removed (the search called with ``adversary=None``). Prints one JSON line per case:
median seconds of ``verify()`` and of its search over ``--repeats`` runs each, the verdict, the stage that
found the counterexample, and how many value-guided rollouts collided.

    python benchmarks/value_adversary.py [--repeats 3] [--grid 201]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import safe_nav_envs  # noqa: F401
from tests.helpers import KinematicModel
from tests.test_routes import SLIVER_OBSTACLES, land_funnel, saddle, split
from tests.test_verdicts import stream
from verifier import counterexample as cex_search
from verifier.verification import verify

CASES = {
    "land funnel (safe, BRT route)": (lambda: gym.make("SafeLandNav-v0"), land_funnel, (0.0005, 0.0005)),
    "saddle into obstacle 1 (unsafe)": (lambda: gym.make("SafeLandNav-v0"), saddle(1.5, 0.0), (0.001, 0.001)),
    "diverging sliver (unsafe)": (lambda: gym.make("SafeLandNav-v0", obstacles=SLIVER_OBSTACLES),
                                  split(0.113), (0.001, 0.001)),
    "stream into obstacle 2 (unsafe)": (lambda: gym.make("SafeLandNav-v0"), stream, (0.006, 0.005)),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--grid", type=int, default=201)
    args = parser.parse_args()
    full_search = cex_search.search

    def without_adversary(*a, **kw):
        return full_search(*a, **(kw | {"adversary": None, "adversary_starts": None}))

    for name, (make, policy, bound) in CASES.items():
        env = make()
        times: dict[str, list[float]] = {"with": [], "without": []}
        search: dict[str, list[float]] = {"with": [], "without": []}
        reports = {}
        verify(env, KinematicModel(), policy, bound, grid=args.grid)  # warm-up (numba, caches)
        for _ in range(args.repeats):
            for mode in ("with", "without"):
                cex_search.search = full_search if mode == "with" else without_adversary
                t0 = time.perf_counter()
                report = verify(env, KinematicModel(), policy, bound, grid=args.grid)
                times[mode].append(time.perf_counter() - t0)
                search[mode].append(report.timings["counterexample_search"])
                reports[mode] = report
        cex_search.search = full_search
        out = {"case": name, "grid": args.grid, "repeats": args.repeats}
        for mode, report in reports.items():
            cex = report.counterexample or {}
            out[mode] = {"verify_s": round(statistics.median(times[mode]), 3),
                         "search_s": round(statistics.median(search[mode]), 3),
                         "verdict": report.verdict, "route": report.route, "found_by": cex.get("kind"),
                         "value_guided_colliding": report.search.get("value_guided_colliding", 0),
                         "safe_fraction": round(report.safe_fraction, 4),
                         "s_safe_exclusions": len(report.s_safe_exclusions)}
        out["verify_ratio"] = round(out["with"]["verify_s"] / out["without"]["verify_s"], 3)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
