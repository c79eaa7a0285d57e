"""scripts/formation_oracle.py: a controller that knows the targets makes formation-4 (and coverage-3) with
continuous actions, so the scene's targets, its ring split and its success metric agree; its discrete pushes map
to the scene's actions. scripts/success_instant.py: a shipped policy's speed at its success instant."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from swarm_mjx.env import discrete_controls

_spec = importlib.util.spec_from_file_location(
    "formation_oracle", Path(__file__).parents[1] / "scripts" / "formation_oracle.py"
)
oracle = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(oracle)
_spec = importlib.util.spec_from_file_location(
    "success_instant", Path(__file__).parents[1] / "scripts" / "success_instant.py"
)
instant = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(instant)


def test_discrete_pushes_follow_the_larger_error_and_rest_within_half_a_push():
    error = np.array([[[0.5, 0.1], [-0.3, 0.0], [0.0, -0.4], [0.05, 0.2], [0.05, -0.08]]])
    full = discrete_controls() * 0.2  # Discrete(5): no-op, -x, +x, -y, +y, each a 0.2 m resting-point move
    np.testing.assert_array_equal(oracle.act(error, "discrete", 5.0, full), [[2, 1, 3, 4, 0]])
    fine = discrete_controls((1.0, 0.25)) * 0.2  # then the quarter pushes, 5-8
    np.testing.assert_array_equal(oracle.act(error, "discrete", 5.0, fine), [[2, 1, 3, 4, 7]])
    np.testing.assert_allclose(oracle.act(error, "continuous", 5.0, full)[0, 0], [1.0, 0.5])


def test_the_continuous_oracle_makes_formation_4():
    row = oracle.run(4, "continuous", episodes=8, seed=0, gain=5.0)
    assert row["success_rate"] >= 0.9, row
    assert row["mean_assigned_distance_at_end"] < 0.1


def test_coverage_targets_are_an_optimal_assignment_and_the_continuous_oracle_covers():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    landmarks = np.array([[0.1, 1.0], [0.0, 0.1], [0.9, 0.0]])  # a permutation of near points
    np.testing.assert_allclose(oracle.assign_landmarks(pos, landmarks), landmarks[[1, 2, 0]])
    row = oracle.run(3, "continuous", episodes=8, seed=0, gain=5.0, scene="coverage")
    assert row["scene"] == "coverage" and row["success_rate"] >= 0.9, row


def test_exploring_oracle_takes_random_actions_at_the_given_rate():
    """``--explore 1.0``: every action random, so the agents wander and no formation stands."""
    row = oracle.run(4, "discrete", episodes=8, seed=0, gain=5.0, explore=1.0)
    assert row["explore"] == 1.0 and row["success_rate"] == 0.0 and row["mean_assigned_distance_at_end"] > 0.3, row


def test_success_instant_times_a_shipped_policy_and_refuses_soccer():
    row = instant.measure("formation-4-sparsemax-cpu", None, episodes=4, seed=11)
    assert row["n"] == 4 and 0.0 <= row["success_rate"] <= 1.0 and row["speed_while_alive_m_s"] > 0, row
    assert row["speed_before_success_m_s"] is None or row["speed_before_success_m_s"] >= 0, row
    with pytest.raises(ValueError, match="expected coverage or formation"):
        instant.measure("soccer", None, episodes=2, seed=0)
