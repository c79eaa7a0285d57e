"""Zero-shot transfer: every seed of trained run folders, greedy, at other team sizes of their scene, no retraining.

    python scripts/transfer_eval.py results/coverage-3-sparse results/coverage-3-dense --sizes 3 5 10
    python scripts/transfer_eval.py --pretrained coverage-5-sparse-gpu coverage-5-sparse-cur-gpu --sizes 5 10

The network does not depend on n, so a run trained at one size plays any other. Per run and size: each seed's
greedy success rate and reward per step over ``--episodes`` episodes (``evaluate.make_periodic``: the seeds in
one batched program, the same keys for every run), printed and written to ``--out`` as JSON after each row.
A shipped policy (``--pretrained``, ``swarm_mjx.pretrained``) plays as a run of one seed, seed 0's key.
``--sampled`` draws the actions from the policy, as in training, instead of the argmax: a diagnostic beside
the paper's greedy metric (each row says which it is).

    python scripts/transfer_eval.py results/formation-6-dense --sizes 6 --sampled
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from swarm_mjx import evaluate, pretrained, restore


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="*", help="run folders (a campaign's results/<run> or --out folders)")
    p.add_argument("--pretrained", nargs="+", default=[], metavar="NAME", help="shipped policies (or scenes' names)")
    p.add_argument("--sizes", type=int, nargs="+", required=True, help="team sizes to play at")
    p.add_argument("--episodes", type=int, default=64, help="episodes per seed and size")
    p.add_argument("--seed", type=int, default=11, help="the evaluation's PRNG seed")
    p.add_argument("--sampled", action="store_true", help="sample the actions from the policy instead of the argmax")
    p.add_argument("--out", type=Path, default=Path("transfer.json"))
    args = p.parse_args()
    if min(args.sizes) < 1 or args.episodes < 1:
        p.error("--sizes and --episodes must be >= 1")
    if not args.runs and not args.pretrained:
        p.error("name run folders, --pretrained policies, or both")
    rows = []
    for run in [*args.runs, *args.pretrained]:
        if isinstance(run, Path):
            name, (_, network, params, cfg) = run.name, restore.load_seeds(run)
        else:  # a shipped policy: one seed's parameters, given a seed axis of one
            name = pretrained.resolve(run)
            _, network, params, cfg = pretrained.load(name)
            params = jax.tree.map(lambda x: x[None], params)
        for n in args.sizes:
            t0 = time.perf_counter()
            scores = evaluate.at_size(cfg.env, n, network, params, args.seed, args.episodes, args.sampled)
            outcome = next(k for k in scores if k not in ("reward_per_step", "episode_length"))
            row = {
                "run": name,
                "trained_n": cfg.env.n_agents,
                "n": n,
                "episodes": args.episodes,
                "actions": "sampled" if args.sampled else "greedy",
                outcome: np.round(scores[outcome], 3).tolist(),
                "reward_per_step": np.round(scores["reward_per_step"], 3).tolist(),
                "seconds": round(time.perf_counter() - t0, 1),
            }
            print(row, flush=True)
            rows.append(row)
            args.out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
