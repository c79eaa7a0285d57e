"""Is the compiled Pallas assignment exact on this machine? The kernels against scipy, and along MJX rollouts.

    python bench/assign_check.py --out bench/results/assign_check.json              # on a GPU: compiled (Triton)
    python bench/assign_check.py --sizes 5 70 --batch 9 --rollout-sizes 5 --rollout-envs 4 --interpret  # a CPU

``tests/test_assign_pallas.py`` checks the kernels against scipy in Pallas interpret mode on the CPU; a kernel that
Triton compiles differently would return wrong assignments fast and silently, and coverage's reward and success
are the assignment's cost. So before ``EnvConfig.assignment_solver`` picks a kernel on a GPU, this script runs
the *compiled* kernels (``interpret=False``; the on-chip kernel for n <= 64, the search kernel above) over:

- matrix families per size (uniform, normal, wide-range, Euclidean, tie-rich integer, all-equal, duplicate rows
  and columns), cold, then warm from their own duals after a small perturbation, then warm from arbitrary duals
  with every third member's duals NaN (a cold solve): each result must be a permutation attaining scipy's optimum
  (``rtol=atol=1e-5`` on the total, in float64), and the returned duals finite;
- coverage rollouts with ``assignment_impl="pallas"`` beside ``"jax"`` from the same states and actions: the
  per-step rewards must agree (``rtol=1e-5``, ``atol=1e-5``), through the warm starts the env carries.

Prints one line per check and writes JSON after each (``benchlib.Rows``); exits 1 if any check fails or raises.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from benchlib import Rows
from scipy.optimize import linear_sum_assignment

import swarm_mjx
from swarm_mjx.assign_pallas import MAX_N_SEARCH, assignment_cost_pallas

FAMILIES = ("uniform", "normal", "wide", "euclidean", "int2", "int4", "equal", "dup_rows", "dup_cols")


def family(rng: np.random.Generator, name: str, n: int) -> np.ndarray:
    """One ``[n, n]`` float32 matrix of a family (ties and degenerate ones included)."""
    if name == "uniform":
        c = rng.uniform(size=(n, n))
    elif name == "normal":
        c = rng.normal(size=(n, n))
    elif name == "wide":
        c = rng.uniform(0.0, 1e3, size=(n, n))
    elif name == "euclidean":
        a, m = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))
        c = np.linalg.norm(a[:, None] - m[None], axis=-1)
    elif name in ("int2", "int4"):
        c = rng.integers(0, int(name[3]), size=(n, n))
    elif name == "equal":
        c = np.full((n, n), 3.25)
    elif name == "dup_rows":
        c = np.tile(rng.integers(0, 3, size=(1, n)), (n, 1))
    elif name == "dup_cols":
        c = np.tile(rng.uniform(size=(n, 1)), (1, n))
    else:
        raise ValueError(f"unknown family {name!r}; valid: {', '.join(FAMILIES)}")
    return np.asarray(c, np.float32)


def failures(costs: np.ndarray, out) -> list[str]:
    """What is wrong with a batch's ``(col_for_row, assigned, duals)``: one line per bad member, none if exact."""
    col, assigned, duals = (np.asarray(x) for x in out)
    bad = []
    if not np.all(np.isfinite(duals)):
        bad.append(f"non-finite duals in {int((~np.isfinite(duals)).any(-1).sum())} members")
    for b, (c, p, a) in enumerate(zip(costs, col, assigned, strict=True)):
        n = c.shape[0]
        if not np.array_equal(np.sort(p), np.arange(n)):
            bad.append(f"member {b}: not a permutation")
            continue
        c64 = c.astype(np.float64)
        got, (r, k) = c64[np.arange(n), p].sum(), linear_sum_assignment(c64)
        best = c64[r, k].sum()
        if not np.isclose(got, best, rtol=1e-5, atol=1e-5):
            bad.append(f"member {b}: total {got:.6g}, scipy's optimum {best:.6g}")
        if not np.array_equal(a, c[np.arange(n), p]):
            bad.append(f"member {b}: assigned costs are not the matrix's entries")
    return bad


def check_matrices(n: int, batch: int, seed: int, interpret: bool) -> dict:
    """Cold, warm from its own duals, and warm from arbitrary duals with NaN members, over every family."""
    rng = np.random.default_rng(seed + n)
    reps = max(1, batch // len(FAMILIES))
    costs = np.stack([family(rng, name, n) for name in FAMILIES for _ in range(reps)])
    solve = jax.jit(lambda c, v: assignment_cost_pallas(c, v, interpret=interpret))
    cold = solve(costs, None)
    moved = (costs + rng.normal(0, 0.05, costs.shape)).astype(np.float32)
    arbitrary = rng.normal(0, 10, costs.shape[:2]).astype(np.float32)
    arbitrary[::3] = np.nan
    bad = {
        "cold": failures(costs, cold),
        "warm": failures(moved, solve(moved, cold[2])),
        "arbitrary_duals": failures(moved, solve(moved, arbitrary)),
    }
    return {"matrices": int(len(costs)), "bad": {k: v[:5] for k, v in bad.items() if v}, "ok": not any(bad.values())}


def check_rollout(n: int, envs: int, steps: int, seed: int) -> dict:
    """Coverage-n rollouts with the Pallas and the JAX assignment from one reset and one action sequence."""
    rewards = {}
    for impl in ("pallas", "jax"):
        env = swarm_mjx.make("coverage", n_agents=n, assignment_impl=impl)
        keys = jax.random.split(jax.random.key(seed), envs)
        actions = jax.random.randint(jax.random.key(seed + 1), (steps, envs, n), 0, 5, dtype=jnp.int32)

        def run(keys, actions, env=env):
            def body(state, a):
                state = jax.vmap(env.step)(state, a)
                return state, state.reward

            return jax.lax.scan(body, jax.vmap(env.reset)(keys), actions)[1]

        rewards[impl] = np.asarray(jax.jit(run)(keys, actions))
    diff = np.abs(rewards["pallas"] - rewards["jax"])
    ok = bool(np.allclose(rewards["pallas"], rewards["jax"], rtol=1e-5, atol=1e-5))
    return {"envs": envs, "steps": steps, "max_abs_diff": float(diff.max()), "ok": ok}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[5, 30, 64, 65, 100, 300])
    p.add_argument("--batch", type=int, default=72, help="matrices per size (a multiple of the 9 families)")
    p.add_argument("--rollout-sizes", type=int, nargs="*", default=[30, 100])
    p.add_argument("--rollout-envs", type=int, default=64)
    p.add_argument("--rollout-steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--interpret", action="store_true", help="the matrices in Pallas interpret mode (as the CPU tests)")
    p.add_argument("--out", type=Path, default=Path("bench/results/assign_check.json"))
    args = p.parse_args(argv)
    if any(not 1 <= n <= MAX_N_SEARCH for n in args.sizes + args.rollout_sizes):
        p.error(f"sizes must be in 1..{MAX_N_SEARCH} (the kernels' range); got {args.sizes + args.rollout_sizes}")
    rows = Rows(args)

    def line(row: dict) -> str:
        return "ok" if row["ok"] else f"FAILED {row.get('bad') or row.get('max_abs_diff')}"

    for n in args.sizes:
        rows.add({"check": "matrices", "n": n}, f"matrices n={n:4d}", line, check_matrices, n, args.batch, args.seed,
                 args.interpret)  # fmt: skip
    for n in args.rollout_sizes:  # the env's kernels run as the backend picks: compiled on a GPU, interpreted on a CPU
        rows.add({"check": "rollout", "n": n}, f"rollout  n={n:4d}", line, check_rollout, n, args.rollout_envs,
                 args.rollout_steps, args.seed)  # fmt: skip
    ok = all(r.get("ok", False) for r in rows.rows)
    print(f"{'all exact' if ok else 'FAILURES'}: {len(rows.rows)} checks; wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
