"""Against hj_reachability 0.7.0 (the `bench` extra): skipped when it is not installed."""

import numpy as np
import pytest

from verifier import DisturbanceBall, DisturbanceBox, Grid, SolverSettings, brt

hj = pytest.importorskip("hj_reachability")
jax = pytest.importorskip("jax")
jnp = pytest.importorskip("jax.numpy")

W, DELTA, R, T = 0.5, 0.1, 0.25, 2.0


def _hj_values(n, preset, disturbance, x64):
    jax.config.update("jax_enable_x64", x64)
    dt = jnp.float64 if x64 else jnp.float32
    a = np.array([[-1.0, -W], [W, -1.0]])

    class Linear(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self, dist_space):
            super().__init__("max", "min", hj.sets.Box(jnp.zeros(1), jnp.zeros(1)), dist_space)

        def open_loop_dynamics(self, state, time):
            return jnp.asarray(a, dtype=dt) @ state

        def control_jacobian(self, state, time):
            return jnp.zeros((2, 1), dtype=dt)

        def disturbance_jacobian(self, state, time):
            return jnp.eye(2, dtype=dt)

    space = (
        hj.sets.Ball(jnp.zeros(2, dtype=dt), DELTA)
        if disturbance == "ball"
        else hj.sets.Box(jnp.full(2, -DELTA, dtype=dt), jnp.full(2, DELTA, dtype=dt))
    )
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.full(2, -4.0, dtype=dt), jnp.full(2, 4.0, dtype=dt)), (n, n)
    )
    settings = hj.SolverSettings.with_accuracy(
        preset, hamiltonian_postprocessor=hj.solver.backwards_reachable_tube
    )
    v0 = jnp.linalg.norm(grid.states, axis=-1) - R
    out = np.asarray(hj.step(settings, Linear(space), grid, 0.0, v0, -T, progress_bar=False))
    jax.config.update("jax_enable_x64", False)
    return out


@pytest.mark.expensive
@pytest.mark.parametrize(
    "preset, scheme, disturbance, x64",
    [
        ("very_high", "weno5", "ball", True),
        ("low", "first", "box", True),
        ("very_high", "weno5", "box", False),
    ],
)
def test_same_tube_as_hj_reachability(preset, scheme, disturbance, x64):
    n = 41
    grid = Grid.from_bounds((-4, -4), (4, 4), (n, n))
    a = np.array([[-1.0, -W], [W, -1.0]])
    dist = DisturbanceBall(DELTA) if disturbance == "ball" else DisturbanceBox(DELTA)
    ours = brt(grid, grid.points @ a.T, np.linalg.norm(grid.points, axis=-1) - R, T, disturbance=dist,
               solver=SolverSettings(scheme=scheme, dtype="float64" if x64 else "float32")).values
    theirs = _hj_values(n, preset, disturbance, x64)
    assert abs(int((ours <= 0).sum()) - int((theirs <= 0).sum())) <= 2
    np.testing.assert_allclose(ours, theirs, atol=1e-10 if x64 else 2e-5)
