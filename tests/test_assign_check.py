"""bench/assign_check.py: the GPU exactness check of the assignment kernels says "exact" only when they are."""

import json
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

_BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(_BENCH))  # assign_check imports benchlib from there, as it does when run as a script
import assign_check  # noqa: E402 -- bench/ is not a package


def _result(costs, perms, duals=None):
    assigned = np.take_along_axis(costs, perms[:, :, None], axis=2)[:, :, 0]
    return perms, assigned, np.zeros(perms.shape) if duals is None else duals


def test_failures_names_each_wrong_member_and_none_of_the_right_ones():
    rng = np.random.default_rng(0)
    costs = np.stack([assign_check.family(rng, name, 6) for name in ("uniform", "euclidean", "int2")])
    best = np.stack([linear_sum_assignment(c)[1] for c in costs]).astype(np.int32)
    assert assign_check.failures(costs, _result(costs, best)) == []
    swapped = best.copy()
    swapped[0, [0, 1]] = swapped[0, [1, 0]]  # a permutation, not optimal for a uniform matrix
    assert [f.split(":")[0] for f in assign_check.failures(costs, _result(costs, swapped))] == ["member 0"]
    repeated = best.copy()
    repeated[2, 0] = repeated[2, 1]
    bad = assign_check.failures(costs, _result(costs, repeated, np.full(best.shape, np.nan)))
    assert bad == ["non-finite duals in 3 members", "member 2: not a permutation"]


def test_interpreted_kernels_pass_the_check_and_write_json(tmp_path):
    """The script end to end on the CPU (interpret mode, both kernels, a short rollout): exit 0, every row ok."""
    out = tmp_path / "check.json"
    argv = ["--sizes", "4", "66", "--batch", "9", "--rollout-sizes", "3", "--rollout-envs", "2", "--rollout-steps",
            "2", "--interpret", "--out", str(out)]  # fmt: skip
    assert assign_check.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["check"], r["n"], r["ok"]) for r in rows] == [
        ("matrices", 4, True), ("matrices", 66, True), ("rollout", 3, True)]  # fmt: skip
