"""A trained soccer team against a team of uniformly random actions or the scripted team
(``evaluate.versus``), as red and as blue, beside the same network's untrained initialisation and the
opponent's own reference game (two random teams; the scripted team against a random one): win, loss and draw
rates, the team's shaped reward per step and its nearest agent's mean distance to the ball; each with the
team's greedy actions and with actions sampled from its policy (as training acts). Writes
``vs_<opponent>.json`` into the run folder (a shipped policy: into ``--out``).

    python train/ppo_mjx.py --scene soccer --out runs/cpu-soccer --no-video
    python scripts/soccer_vs_random.py runs/cpu-soccer                        # against random actions
    python scripts/soccer_vs_random.py --pretrained soccer-2v2-cpu --opponent scripted --n-agents 20 --out r/
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax

from swarm_mjx import evaluate, pretrained, restore, runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, nargs="?", help="a soccer run folder (train/ppo_mjx.py --out)")
    parser.add_argument("--pretrained", help="a shipped policy, not a run folder (python -m swarm_mjx.pretrained)")
    parser.add_argument("--n-agents", type=int, help="with --pretrained: both teams together (default: as trained)")
    parser.add_argument("--opponent", choices=evaluate.OPPONENTS, default="random")
    parser.add_argument("--episodes", type=int, default=64, help="episodes per colour")
    parser.add_argument("--out", type=Path, help="the folder for the JSON (default: the run folder)")
    args = parser.parse_args()
    if (args.run is None) == (args.pretrained is None):
        parser.error("give exactly one of: a run folder, --pretrained NAME")
    if args.pretrained is not None and args.out is None:
        parser.error("--pretrained needs --out (the folder for the JSON)")
    if args.pretrained is not None:
        env, network, params, cfg = pretrained.load(args.pretrained, args.n_agents)
    else:
        env, network, params, cfg = restore.load_run(args.run)
    _, learner = restore.build(cfg)
    untrained = jax.jit(learner.init)(jax.random.PRNGKey(cfg.run.seed)).params
    key = jax.random.PRNGKey(7)
    out = {"episodes_per_colour": args.episodes, "opponent": args.opponent, "n_agents": env.n_agents}
    for name, p in (("trained", params), ("untrained", untrained)):
        for kind, greedy in ((name, True), (f"{name}_sampled", False)):
            out[kind] = evaluate.versus(env, network, p, key, args.opponent, args.episodes, greedy)
            print(kind, {k: round(v, 4) for k, v in out[kind].items()}, flush=True)
    folder = args.out or args.run
    folder.mkdir(parents=True, exist_ok=True)
    runs.write_json(folder / f"vs_{args.opponent}.json", out)
    print(f"wrote {folder / f'vs_{args.opponent}.json'}")


if __name__ == "__main__":
    main()
