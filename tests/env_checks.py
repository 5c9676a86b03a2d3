"""Checks shared by the per-env test files (not a test module itself)."""

import numpy as np


def assert_true_step_batched_and_pure(env, true_step, states, actions):
    """``env.true_step`` is batched, equals the module-level ``true_step`` row by row and as a batch,
    and touches neither its inputs nor the env's state; returns its output."""
    s_copy, a_copy = states.copy(), actions.copy()
    env.reset(seed=0)
    before = env.state.copy()
    out = env.true_step(states, actions)
    assert out.shape == states.shape
    np.testing.assert_array_equal(states, s_copy)
    np.testing.assert_array_equal(actions, a_copy)
    np.testing.assert_array_equal(env.state, before)
    rows = np.array([true_step(s, a) for s, a in zip(states, actions, strict=True)])
    np.testing.assert_allclose(out, rows, atol=1e-15)
    np.testing.assert_array_equal(out, true_step(states, actions))
    return out
