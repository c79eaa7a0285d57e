"""Soccer cross-play: saved team policies play each other, the paper's table as Markdown and JSON.

    python train/crossplay.py runs/soccer-sparse-* runs/soccer-dense-* runs/soccer-sparsemax-* \
        --episodes 50 --out docs/results/crossplay

Each run folder is one algorithm (named by its attention type, or --names); every (red, blue) pair plays
--episodes greedy episodes. Writes OUT.md and OUT.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

from swarm_mjx import evaluate, restore, runs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run folders of a two-team scene (soccer)")
    p.add_argument("--names", nargs="+", default=None, help="one per run (default: the attention type)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("crossplay"))
    args = p.parse_args()
    if args.names is not None and len(args.names) != len(args.runs):
        p.error(f"--names needs one name per run ({len(args.runs)}), got {len(args.names)}")
    teams, env, sizes = {}, None, set()
    for i, run_dir in enumerate(args.runs):
        env_i, net, params, cfg = restore.load_run(run_dir)
        if env_i.num_teams != 2:
            p.error(f"{run_dir} is a {cfg.env.scene} run; cross-play needs a scene of two teams (soccer)")
        name = args.names[i] if args.names else cfg.network.label
        if name in teams:
            name = f"{name}-{run_dir.name}"
        teams[name] = (net, params)
        sizes.add(env_i.n_agents)
        env = env or env_i
    if len(sizes) > 1:
        p.error(f"the runs were trained with different team sizes {sorted(sizes)}")
    result = evaluate.cross_play(env, teams, jax.random.PRNGKey(args.seed), args.episodes)
    result["runs"] = {name: str(r) for name, r in zip(teams, args.runs, strict=True)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    md = evaluate.table_markdown(result)
    args.out.with_suffix(".md").write_text(md)
    runs.write_json(args.out.with_suffix(".json"), result)
    print(md)


if __name__ == "__main__":
    main()
