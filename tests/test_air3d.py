"""Air3D, hj_reachability's quickstart control game (benchmarks/air3d.py), against hj_reachability 0.7.0.

The comparison with hj_reachability is skipped when it is not installed (the `bench` extra); the checks
of the problem and of our own solve need nothing but SafeNav and always run. Not timed here: see the
benchmark.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "air3d_benchmark", Path(__file__).resolve().parents[1] / "benchmarks" / "air3d.py"
)
air3d = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(air3d)


def test_air3d_problem_is_the_hamiltonian_of_the_game():
    """max_k p . F_k - |p_psi| equals hj's p . f + max_u p . G_u u + min_d p . G_d d at random p."""
    grid, fields, delta, _target = air3d.air3d_problem()
    rng = np.random.default_rng(0)
    p = rng.normal(size=(*grid.shape, 3))
    ours = np.max(np.einsum("k...i,...i->k...", fields, p), axis=0) - np.sum(delta * np.abs(p), axis=-1)
    x, y, psi = (grid.points[..., i] for i in range(3))
    f = np.stack([-5 + 5 * np.cos(psi), 5 * np.sin(psi), 0 * psi], axis=-1)
    g_u = np.stack([y, -x, -np.ones_like(x)], axis=-1)
    theirs = np.sum(p * f, -1) + np.abs(np.sum(p * g_u, -1)) - np.abs(p[..., 2])
    np.testing.assert_allclose(ours, theirs, atol=1e-12)
    assert grid.spacing[2] == pytest.approx(2 * np.pi / 50) and grid.axes[0][-1] == 20.0


@pytest.fixture(scope="module")
def ours():
    return air3d.solve_ours("float32")


@pytest.mark.expensive
def test_air3d_brt_without_hj_reachability(ours):
    """Our solve alone: the tube holds the target and never shrinks (V <= l), it is neither empty nor
    everything, and the evader's best turn per node is one of the two candidates, both used somewhere."""
    _grid, _fields, _delta, target = air3d.air3d_problem()
    assert np.all(ours.values <= target + 1e-5)  # float32 rounding of the RK stages: about 1e-6
    assert ours.tube[target <= 0].all() and 0 < ours.tube.mean() < 1
    assert set(np.unique(ours.control_index)) == {0, 1}


@pytest.mark.expensive
def test_air3d_brt_agrees_with_hj_reachability(ours):
    pytest.importorskip("hj_reachability")
    jax = pytest.importorskip("jax")
    try:
        theirs = air3d.hj_solver("float32")()
    finally:
        jax.config.update("jax_enable_x64", False)
    stats = air3d.compare(ours.values, theirs)
    assert stats["sign_agreement_outside_band"] >= 0.999, stats
    assert stats["sign_agreement"] >= 0.995, stats
    assert abs(stats["inside_ours"] - stats["inside_hj"]) <= 0.005 * stats["inside_hj"], stats
    assert stats["max_abs_diff"] < 0.05, stats


def test_band_of_the_zero_level_wraps_in_psi():
    v = np.ones((9, 8, 10))
    v[4, 4, 0] = -1.0
    band = air3d.near_zero_level(v, cells=2)
    assert band[4, 4, 9] and band[4, 4, 8] and not band[4, 4, 7]  # wraps around psi
    assert band[2, 6, 2] and not band[1, 4, 0] and band[4, 4, 0]
