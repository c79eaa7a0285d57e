"""The learning ladder's small sizes on the CPU: PPO on coverage (or formation) at a few team sizes, the greedy
policy's success rate over 30 episodes after every ``--eval-every`` env steps, and the env steps to 50% and
80% success. One seed per row unless ``--seeds``; prints a table and writes JSON after every row.

    python scripts/ladder_cpu.py --ns 1 2 3 --attentions dense sparse --total-steps 200000
    python scripts/ladder_cpu.py --ns 3 --lr 3e-4 1e-3 --num-envs 64 --out runs/ladder-lr.json
    python scripts/ladder_cpu.py --ns 2 3 5 --curriculum --out runs/ladder-curriculum.json

``--curriculum``: each size after the first starts from the parameters the size before it ended with (the
network does not depend on n; ``Learner.warm_start``: a fresh optimiser and episodes), so its steps to
success compare with the same size trained from scratch.

Hyperparameters are flags so that what was tried can be written down beside what it gave (docs/RESULTS.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import swarm_mjx
from swarm_mjx import config, evaluate
from swarm_mjx.learners import LEARNERS
from swarm_mjx.nn import attention_sparsity


def steps_to(curve: list[dict], level: float) -> int | None:
    """The first evaluated env-step count whose greedy success rate reached ``level`` (None: never)."""
    return next((row["env_steps"] for row in curve if row["success_rate"] >= level), None)


def _onehot_rows(weights, mask):
    """The fraction of rows with an allowed entry whose weights have exactly one nonzero."""
    mask = jnp.broadcast_to(mask, weights.shape)
    has_any = mask.any(-1)
    onehot = (weights > 0).sum(-1) == 1
    return (onehot & has_any).sum() / jnp.maximum(has_any.sum(), 1)


def make_diagnose(env, network, num_envs: int = 64):
    """``diagnose(params, key) -> dict``: the attention as the network has it at ``num_envs`` fresh episodes'
    first step: the fraction of exact zeros among allowed entries (entity and agent attention), the mean
    largest entity weight, the fraction of one-hot rows (where sparsemax passes no gradient to the logits),
    and every adaptive normaliser's scale gamma (``--diagnose``)."""

    def one(params, key):
        _, _, aux = network.apply(params, env.reset(key).obs)
        return aux

    def diagnose(params, key):
        aux = jax.vmap(one, in_axes=(None, 0))(params, jax.random.split(key, num_envs))
        out = {
            "entity_zeros": attention_sparsity(aux["entity_attention"], aux["entity_mask"]),
            "agent_zeros": attention_sparsity(aux["agent_attention"], aux["agent_mask"]),
            "entity_max": aux["entity_attention"].max(-1).mean(),
            # A row with one nonzero weight: sparsemax's Jacobian there is 0, so no gradient reaches its logits.
            "entity_onehot": _onehot_rows(aux["entity_attention"], aux["entity_mask"]),
            "agent_onehot": _onehot_rows(aux["agent_attention"], aux["agent_mask"]),
        }
        for path, leaf in jax.tree_util.tree_leaves_with_path(params):
            if "gamma_raw" in jax.tree_util.keystr(path):
                name = ".".join(str(k.key) for k in path[1:-2])  # the attention module that owns it
                out[f"gamma/{name}"] = jax.nn.softplus(leaf)
        return out

    return jax.jit(diagnose)


def run(scene, n, attention, seed, args, lr, episode_length, init_params=None, init_n=None) -> tuple[dict, object]:
    """(the row, the final parameters); ``init_params``: start from these (trained at ``init_n`` agents)."""
    env = swarm_mjx.make(scene, n_agents=n, episode_length=episode_length, push_levels=tuple(args.push_levels))
    base = config.preset("ppo", "cpu")
    learner_cfg = dataclasses.replace(
        base.learner,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        total_steps=args.total_steps,
        update_epochs=args.epochs,
        num_minibatches=args.minibatches,
        learning_rate=lr,
        normaliser_lr_scale=args.normaliser_lr_scale,
    )
    network_cfg = dataclasses.replace(
        base.network,
        attention=attention,
        hidden=args.hidden,
        sparse_pool=args.sparse_pool,
        sparse_init=args.sparse_init,
        entity_attention=args.entity_attention,
        activations=args.activations,
        entity_layers=args.entity_layers,
    )
    learner = LEARNERS["ppo"].make(learner_cfg, network_cfg, env)
    per_call = max(1, args.eval_every // learner.steps_per_update)
    state = jax.jit(learner.init)(jax.random.PRNGKey(seed))
    if init_params is not None:
        state = learner.warm_start(state, init_params)
    update = jax.jit(learner.make_update(per_call))
    score = evaluate.make_periodic(env, learner.network, 30)  # over a leading seeds axis
    add_seed_axis = jax.jit(lambda tree: jax.tree.map(lambda x: x[None], tree))
    diagnose = make_diagnose(env, learner.network) if args.diagnose else None
    curve, t0 = [], time.perf_counter()
    keys = jax.random.PRNGKey(1000 + seed)[None]
    zero_shot = None
    if init_params is not None:  # the parameters as they come, before any training at this size
        zero_shot = {k: float(v[0]) for k, v in score(add_seed_axis(state.params), keys).items()}
        print(f"  {scene}-{n} from {init_n}, before training here: {zero_shot}", flush=True)
    for call in range(learner.num_updates // per_call):
        state, metrics = update(state)
        scores = {k: float(v[0]) for k, v in score(add_seed_axis(state.params), keys).items()}
        row = {
            "env_steps": (call + 1) * per_call * learner.steps_per_update,
            "wall_s": round(time.perf_counter() - t0, 1),
            "success_rate": scores["success_rate"],
            "reward_per_step": scores["reward_per_step"],
            "train_success": float(np.mean(jax.device_get(metrics["episode/success"]))),
        }
        if diagnose is not None:
            row.update({k: round(float(v), 4) for k, v in diagnose(state.params, keys[0]).items()})
        curve.append(row)
        print(f"  {scene}-{n} {attention} lr={lr:g} seed={seed}: {row}", flush=True)
        if row["success_rate"] >= args.stop_at:
            break
    return {
        "scene": scene,
        "n_agents": n,
        "init_from_n": init_n,
        "zero_shot": zero_shot,
        "attention": network_cfg.label,
        "seed": seed,
        "learning_rate": lr,
        "normaliser_lr_scale": learner_cfg.normaliser_lr_scale,
        "activations": network_cfg.activations,
        "entity_layers": network_cfg.entity_layers,
        "episode_length": episode_length,
        "push_levels": list(args.push_levels),
        "to_50": steps_to(curve, 0.5),
        "to_80": steps_to(curve, 0.8),
        "curve": curve,
    }, state.params


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default="coverage", choices=("coverage", "formation"))
    p.add_argument("--ns", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--attentions", nargs="+", default=["dense"], choices=("sparse", "dense", "sparsemax"))
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--first-seed", type=int, default=0, help="seeds run from this one up")
    p.add_argument("--lr", type=float, nargs="+", default=[1e-3])
    p.add_argument("--episode-length", type=int, nargs="+", default=[50])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument(
        "--push-levels", type=float, nargs="+", default=[1.0], help="EnvConfig.push_levels: 1.0 0.25 for Discrete(9)"
    )
    p.add_argument("--num-steps", type=int, default=32)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--entity-attention", choices=("same", "sparse", "dense", "sparsemax"), default="same")
    p.add_argument("--sparse-pool", choices=("sum", "mean"), default="sum", help="sparse: the paper's sum or a mean")
    p.add_argument(
        "--sparse-init", choices=("paper", "sparsemax"), default="paper", help="sparse: start as plain sparsemax"
    )
    p.add_argument(
        "--activations", choices=("float32", "bfloat16"), default="float32", help="the network's activations' dtype"
    )
    p.add_argument(
        "--entity-layers", type=int, default=2, help="the entity encoder's layers: 2 (the paper) or 1 (a variant)"
    )
    p.add_argument("--total-steps", type=int, default=200_000)
    p.add_argument("--eval-every", type=int, default=16_384, help="env steps between greedy evaluations")
    p.add_argument("--stop-at", type=float, default=0.9, help="stop a row once greedy success reaches this")
    p.add_argument("--diagnose", action="store_true", help="record attention sparsity and gamma at every evaluation")
    p.add_argument("--curriculum", action="store_true", help="each n starts from the previous n's parameters")
    p.add_argument(
        "--normaliser-lr-scale", type=float, default=1.0, help="sparse: the normalisers' learning rate / --lr"
    )
    p.add_argument("--out", type=Path, default=Path("runs/ladder_cpu.json"))
    args = p.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    grid = itertools.product(
        args.attentions, args.lr, args.episode_length, range(args.first_seed, args.first_seed + args.seeds)
    )
    for attention, lr, length, seed in grid:
        params, prev = None, None  # n varies fastest: a curriculum carries the parameters along it
        for n in args.ns:
            row, final = run(args.scene, n, attention, seed, args, lr, length, params, prev)
            rows.append(row)
            if args.curriculum:
                params, prev = final, n
            record = {"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}
            args.out.write_text(json.dumps(record, indent=1))
    print("| n | from n | attention | lr | episode | seed | steps to 50% | steps to 80% | last success | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        last = r["curve"][-1]
        print(
            f"| {r['n_agents']} | {r['init_from_n'] or '-'} | {r['attention']} | {r['learning_rate']:g} "
            f"| {r['episode_length']} | {r['seed']} | {r['to_50']} | {r['to_80']} | {last['success_rate']:.2f} "
            f"| {last['wall_s']} |"
        )


if __name__ == "__main__":
    main()
