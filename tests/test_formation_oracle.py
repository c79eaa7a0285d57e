"""scripts/formation_oracle.py: a controller that knows the targets makes formation-4 with continuous actions, so
the scene's targets, its ring split and its success metric agree; its discrete pushes map to the scene's actions."""

import importlib.util
from pathlib import Path

import numpy as np

from swarm_mjx.env import discrete_controls

_spec = importlib.util.spec_from_file_location(
    "formation_oracle", Path(__file__).parents[1] / "scripts" / "formation_oracle.py"
)
oracle = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(oracle)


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
