"""PPO training throughput per scene, attention and speed setting, with FLOP counts and a phase split.

    python bench/train_throughput.py                                      # the default grid (long on a CPU)
    python bench/train_throughput.py --scenes coverage --attentions sparse --num-envs 1024 --settings main fast

Per row: env steps/s of whole jitted updates (after a compiling warm-up call); FLOP per env step from
XLA's cost analysis of an un-looped forward (one env) and of the PPO loss's gradient over one minibatch
(XLA counts a loop body once, so the looped update's own figure would be wrong); the achieved TFLOP/s;
the same analysis's bytes accessed per env step (a forward over a batch of envs, the gradient over a
minibatch) and the achieved TB/s, to say whether an update is bound by memory traffic (the figure is the
backend's own: a CPU's fusion is not a GPU's, so compare it only on one machine); and one update split into
rollout, GAE and epochs, each timed as its own jitted function (``ppo.Phases``). Beside the GNN rows, in
the same process, the floor of what this PPO loop costs: the same loop with an IPPO-style MLP policy
(separate 64-64 tanh actor and critic over a flat observation, as JaxMARL's baselines train
``MPE_simple_spread_v3``). Prints a table and writes JSON after every row; a row is also saved, marked
``partial``, as soon as its throughput is timed, and a progress line follows each stage: on a GPU the
analysis after the timing compiles programs of its own and can take minutes (``--no-analysis`` skips it).

Speed settings (``--settings``), the network and PPO options each names (``SETTINGS``):
  main:   the code as it was before the speed work (unfolded entity attention, sorted sparsemax, no
          remat, a second forward per rollout step for the final observations);
  fast:   every exact lever (the defaults now); ``fast-bf16``: and bfloat16 activations; ``fast-pallas``: and
          the adaptive normaliser's MLPs as fused Pallas kernels (``normaliser_kernel="pallas"``: the default on
          one GPU until 2026-12-21, through ``GNNConfig.normaliser_kernel="auto"``); ``fast-pallas-dot``: those
          kernels with the backward's weight gradients as float32 ``tl.dot``s accumulated per env (``normaliser_kernel=
          "pallas-dot"``); ``fast-pallas-acc``: summed elementwise per env and reduced once (``normaliser_kernel=
          "pallas-acc"``, the default on one GPU 2026-12-21 to 12-22), ``fast-pallas-acc-bf16`` and
          ``fast-pallas-acc-entity`` the same with bfloat16 or with the fused entity kernels (below);
          ``fast-pallas-acc-hidden``: its MLP kernels' tiles ``[K, block]`` (``"pallas-acc-hidden"``, the
          default on one GPU since 2026-12-22, so ``fast`` there too), ``fast-pallas-acc-hidden-bf16`` and
          ``fast-pallas-acc-hidden-entity`` that with bfloat16 or the fused entity kernels;
          ``fast-pallas-bf16``: ``fast-pallas`` and bfloat16; ``fast-fused``:
          the whole adaptive normaliser as one fused Pallas kernel per pass (``normaliser_kernel="fused"``);
          ``fast-entity``: the entity encoder inside the entity attention's fused kernels
          (``entity_kernel="pallas"``); ``fast-pallas-entity``: with the Pallas normaliser as well;
          ``...-enc1``: a cheaper variant, not the paper's network, with a one-layer entity encoder
          (``entity_layers=1``; ``GNNConfig.entity_layers``, label suffix "-enc1");
  one row per lever alone on top of ``main`` (``+fold``, ``+pairwise``, ``+remat``, ``+one-forward``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import re
import time
from datetime import date
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from benchlib import cost

import swarm_mjx
from swarm_mjx import acting, ppo
from swarm_mjx.nn import make_network

_SPARSEMAX = importlib.import_module("swarm_mjx.nn.sparsemax")  # the module (the package exports the function)

_MAIN = {"fold_entity_attention": False, "remat": False, "sort": True, "final_value_fraction": 1.0}
_FAST = {"fold_entity_attention": True, "remat": True, "sort": False, "final_value_fraction": 0.125}
SETTINGS: dict[str, dict] = {
    "main": _MAIN,
    "fast": _FAST,
    "fast-bf16": {**_FAST, "dtype": "bfloat16"},
    "+fold": {**_MAIN, "fold_entity_attention": True},
    "+pairwise": {**_MAIN, "sort": False},
    "+remat": {**_MAIN, "remat": True},
    "+one-forward": {**_MAIN, "final_value_fraction": 0.125},
    "fast-noremat": {**_FAST, "remat": False},
    "fast-pallas": {**_FAST, "normaliser_kernel": "pallas"},
    "fast-pallas-dot": {**_FAST, "normaliser_kernel": "pallas-dot"},
    "fast-pallas-acc": {**_FAST, "normaliser_kernel": "pallas-acc"},
    "fast-pallas-acc-bf16": {**_FAST, "normaliser_kernel": "pallas-acc", "dtype": "bfloat16"},
    "fast-pallas-acc-hidden": {**_FAST, "normaliser_kernel": "pallas-acc-hidden"},
    "fast-pallas-acc-entity": {**_FAST, "normaliser_kernel": "pallas-acc", "entity_kernel": "pallas"},
    "fast-pallas-acc-hidden-bf16": {**_FAST, "normaliser_kernel": "pallas-acc-hidden", "dtype": "bfloat16"},
    "fast-pallas-acc-hidden-entity": {**_FAST, "normaliser_kernel": "pallas-acc-hidden", "entity_kernel": "pallas"},
    "fast-pallas-bf16": {**_FAST, "normaliser_kernel": "pallas", "dtype": "bfloat16"},
    "fast-fused": {**_FAST, "normaliser_kernel": "fused"},
    "fast-entity": {**_FAST, "entity_kernel": "pallas"},
    "fast-pallas-entity": {**_FAST, "normaliser_kernel": "pallas", "entity_kernel": "pallas"},
    # a cheaper named variant, not the paper's network: a one-layer entity encoder (label suffix "-enc1")
    "fast-enc1": {**_FAST, "entity_layers": 1},
    "fast-pallas-acc-hidden-enc1": {**_FAST, "normaliser_kernel": "pallas-acc-hidden", "entity_layers": 1},
    "fast-pallas-acc-hidden-bf16-enc1": {
        **_FAST,
        "normaliser_kernel": "pallas-acc-hidden",
        "dtype": "bfloat16",
        "entity_layers": 1,
    },
}
SCENE_AGENTS = {"coverage": 30, "formation": 20, "soccer": 20}
FORWARD_BATCH = 256
"""Envs in the forward whose memory traffic is counted (per env: the batch's bytes over its size)."""


class MLPPolicy(nn.Module):
    """IPPO's MLP actor and critic (64-64 tanh each) over a flat per-agent observation: own state, entities
    and the other agents' relative positions (JaxMARL's simple_spread observation, without comms)."""

    num_actions: int = 5

    @nn.compact
    def __call__(self, obs):
        n = obs.self.shape[0]
        rel = obs.self[None, :, :2] - obs.self[:, None, :2]  # [N, N, 2]
        others = rel[~np.eye(n, dtype=bool)].reshape(n, (n - 1) * 2)
        x = jnp.concatenate([acting.flat_obs(obs), others], axis=-1)

        def tower(out: int, name: str) -> jax.Array:
            h = x
            for i in range(2):
                h = jnp.tanh(nn.Dense(64, kernel_init=nn.initializers.orthogonal(2**0.5), name=f"{name}_{i}")(h))
            return nn.Dense(out, kernel_init=nn.initializers.orthogonal(0.01 if out > 1 else 1.0), name=name)(h)

        return tower(self.num_actions, "actor"), tower(1, "critic")[..., 0], {}


@contextlib.contextmanager
def sparsemax_sorted(sort: bool):
    """Trace sparsemax with the sort-based threshold (the old path) instead of the pairwise one."""
    old = _SPARSEMAX.PAIRWISE_MAX_D
    _SPARSEMAX.PAIRWISE_MAX_D = 0 if sort else old
    try:
        yield
    finally:
        _SPARSEMAX.PAIRWISE_MAX_D = old


def _timed(fn, *args, repeat: int = 1, warm: bool = False):
    """(output, seconds per call) of ``fn(*args)``; first a call that compiles and warms, unless ``warm``."""
    out = None if warm else jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = jax.block_until_ready(fn(*args))
    return out, (time.perf_counter() - t0) / repeat


def _build(scene: str, attention: str, setting: str, num_envs: int, args):
    """(env, PPOConfig, network, sort) of one row: ``sort`` traces sparsemax with the sort-based threshold."""
    opts = dict(SETTINGS[setting])
    sort = opts.pop("sort", False)
    fraction = opts.pop("final_value_fraction")
    if "dtype" in opts:
        opts["dtype"] = jnp.dtype(opts["dtype"])
    env = swarm_mjx.make(scene, n_agents=SCENE_AGENTS[scene])
    cfg = ppo.PPOConfig(
        num_envs=num_envs,
        num_steps=args.num_steps,
        num_minibatches=args.num_minibatches,
        update_epochs=args.update_epochs,
        total_steps=num_envs * args.num_steps * args.updates,
        final_value_fraction=fraction,
    )
    if attention == "mlp":
        net = MLPPolicy()
    else:
        net = make_network(attention, env.num_actions, multi_relational=env.num_teams > 1, **opts)
    return env, cfg, net, sort


GRAPH_OPS = ("while", "reduce", "dot_general", "sort", "case", "custom_call")


def graph(scene: str, attention: str, setting: str, num_envs: int, args) -> dict:
    """One row's update as traced, not compiled: StableHLO op counts of the lowered update (all ops, and
    ``GRAPH_OPS``) and the seconds tracing and lowering took. Compares the size of the program each setting
    hands XLA on any machine; what XLA's GPU backend then makes of it (fusions, autotuning) it does not say."""
    env, cfg, net, sort = _build(scene, attention, setting, num_envs, args)
    t0 = time.perf_counter()
    with sparsemax_sorted(sort):
        tr = ppo.make_train(cfg, env, net, updates_per_call=args.updates)
        text = jax.jit(tr.update).lower(jax.eval_shape(tr.init, jax.random.PRNGKey(0))).as_text()
    ops = re.findall(r"= \"?stablehlo\.([a-z_]+)", text)
    return {
        "scene": scene,
        "attention": attention,
        "setting": setting,
        "num_envs": num_envs,
        "ops": len(ops),
        **{name: ops.count(name) for name in GRAPH_OPS},
        "lower_s": time.perf_counter() - t0,
    }


def measure(scene: str, attention: str, setting: str, num_envs: int, args, partial=None) -> dict:
    """One row. ``partial(row)``, if given, receives the row as soon as the throughput is timed (before the
    cost analysis and the phase split, which compile programs of their own), and ``args.analysis=False``
    skips those (their columns NaN): a call cut short still returns the throughput."""
    env, cfg, net, sort = _build(scene, attention, setting, num_envs, args)
    fraction = cfg.final_value_fraction
    t_row = time.perf_counter()

    def stage(name: str) -> None:
        print(f"  {scene} {attention} {setting} {num_envs}: {name} at +{time.perf_counter() - t_row:.0f}s", flush=True)

    nan = float("nan")
    with sparsemax_sorted(sort):
        tr = ppo.make_train(cfg, env, net, updates_per_call=args.updates)
        t0 = time.perf_counter()
        state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0)))
        stage("init compiled and run")
        state, _ = jax.block_until_ready(tr.update(state))
        compile_s = time.perf_counter() - t0
        stage("update compiled and run")
        (state, m), dt = _timed(tr.update, state, warm=True)  # compiled and run once already
        steps = cfg.steps_per_update * args.updates
        row = {
            "scene": scene,
            "attention": attention,
            "setting": setting,
            "options": SETTINGS[setting],
            "n_agents": env.n_agents,
            "num_envs": num_envs,
            "num_steps": cfg.num_steps,
            "num_minibatches": cfg.num_minibatches,
            "update_epochs": cfg.update_epochs,
            "env_steps_per_s": steps / dt,
            "seconds_per_update": dt / args.updates,
            "compile_and_first_call_s": compile_s,
            "finite": bool(jnp.isfinite(m["loss/value"]).all()),
        }
        stage(f"timed: {row['env_steps_per_s'] / 1e3:.1f}k env steps/s")
        if partial is not None:
            partial({**row, "partial": True})
        fwd = fwd_bytes = grad = grad_bytes = t_collect = t_gae = t_learn = nan
        mb = cfg.steps_per_update // cfg.num_minibatches
        if args.analysis:
            # FLOPs of one un-looped forward (one env) and of the loss gradient over one minibatch.
            one_obs = jax.tree.map(lambda x: x[0], state.env_state.obs)
            fwd = cost(lambda p, o: net.apply(p, o)[:2], state.params, one_obs)[0]
            # Memory traffic of a forward over a batch of envs (over one env, the parameters' reads would
            # count once per env): bytes per env, as XLA's fusion for this backend has them.
            fb = min(num_envs, FORWARD_BATCH)
            some_obs = jax.tree.map(lambda x: x[:fb], state.env_state.obs)
            fwd_bytes = cost(jax.vmap(lambda p, o: net.apply(p, o)[:2], (None, 0)), state.params, some_obs)[1] / fb
            stage("forward cost analysed")
            (runner, traj, _), t_collect = _timed(tr.phases.collect, state)
            batch, t_gae = _timed(tr.phases.advantages, traj)
            t_learn = _timed(tr.phases.learn, runner, batch)[1] if args.phases else nan
            stage("phases timed")
            minibatch = jax.tree.map(lambda x: x[:mb], batch)
            grad, grad_bytes = cost(
                lambda p, b: jax.grad(lambda q: ppo.ppo_loss(q, net.apply, b, cfg)[0])(p), state.params, minibatch
            )
            stage("loss gradient cost analysed")
    rollout_forwards = 1 + (cfg.final_value_capacity / num_envs if fraction < 1 else 1.0)
    flop_per_step = rollout_forwards * fwd + cfg.update_epochs * grad / mb
    bytes_per_step = rollout_forwards * fwd_bytes + cfg.update_epochs * grad_bytes / mb
    sps = row["env_steps_per_s"]
    return {
        **row,
        "forward_mflop_per_env": fwd / 1e6,
        "loss_grad_mflop_per_sample": grad / mb / 1e6,
        "gflop_per_env_step": flop_per_step / 1e9,
        "achieved_tflop_s": flop_per_step * sps / 1e12,
        "forward_mb_per_env": fwd_bytes / 1e6,
        "loss_grad_mb_per_sample": grad_bytes / mb / 1e6,
        "mb_per_env_step": bytes_per_step / 1e6,
        "achieved_tb_s": bytes_per_step * sps / 1e12,
        "phase_s": {"rollout": t_collect, "gae": t_gae, "epochs": t_learn},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", nargs="+", default=["coverage", "formation", "soccer"], choices=list(SCENE_AGENTS))
    p.add_argument("--attentions", nargs="+", default=["sparse", "dense", "sparsemax"], help="'mlp': the peer")
    p.add_argument("--settings", nargs="+", default=["main", "fast", "fast-bf16"], choices=list(SETTINGS))
    p.add_argument("--num-envs", nargs="+", type=int, default=[1024, 4096])
    p.add_argument("--num-steps", type=int, default=32)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--updates", type=int, default=1, help="updates per timed jitted call")
    p.add_argument("--peer", action=argparse.BooleanOptionalAction, default=True, help="the MLP-policy rows")
    p.add_argument(
        "--phases", action=argparse.BooleanOptionalAction, default=True, help="time the epochs on their own too"
    )
    p.add_argument(
        "--analysis",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the FLOP/bytes cost analysis and the phase split after the timing (they compile programs of their "
        "own: minutes on a GPU); each row is saved, marked partial, as soon as its throughput is timed",
    )
    p.add_argument(
        "--graph-only",
        action="store_true",
        help="no compile, no timing: each row's lowered update, its StableHLO op counts (cheap on a CPU)",
    )
    p.add_argument("--out", type=Path, default=Path("bench/results/train_throughput.json"))
    args = p.parse_args()
    for a in args.attentions:
        if a not in ("sparse", "dense", "sparsemax", "mlp"):
            p.error(f"--attentions: {a!r} is not one of sparse, dense, sparsemax, mlp (the peer)")
    meta = {
        "date": date.today().isoformat(),
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "argv": vars(args) | {"out": str(args.out)},
    }
    print(meta, flush=True)
    grid = [(s, a, st, b) for b in args.num_envs for s in args.scenes for a in args.attentions for st in args.settings]
    if args.peer:
        grid += [("coverage", "mlp", "fast", b) for b in args.num_envs]
    rows = []

    def save(extra=()) -> None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"meta": meta, "rows": [*rows, *extra]}, indent=1))

    if args.graph_only:
        print(f"{'scene':9s} {'attention':9s} {'setting':13s} {'B':>5s} {'ops':>6s} " + " ".join(GRAPH_OPS))
        for scene, att, setting, b in grid:
            rows.append(graph(scene, att, setting, b, args))
            counts = " ".join(f"{rows[-1][k]:{len(k)}d}" for k in GRAPH_OPS)
            print(f"{scene:9s} {att:9s} {setting:13s} {b:5d} {rows[-1]['ops']:6d} {counts}", flush=True)
            save()
        print(f"wrote {args.out}")
        return
    print(
        f"{'scene':9s} {'attention':9s} {'setting':13s} {'B':>5s} {'env st/s':>9s} {'GFLOP/st':>8s} "
        f"{'TFLOP/s':>7s} {'MB/st':>6s} {'TB/s':>5s} {'rollout':>7s} {'gae':>6s} {'epochs':>7s} {'compile':>7s}"
    )
    for scene, att, setting, b in grid:
        try:
            r = measure(scene, att, setting, b, args, partial=lambda row: save([row]))
        except Exception as e:  # noqa: BLE001 -- one failing row (e.g. out of memory) must not lose the rest
            r = {"scene": scene, "attention": att, "setting": setting, "num_envs": b, "error": repr(e)[:500]}
            print(f"{scene:9s} {att:9s} {setting:13s} {b:5d} ERROR {r['error'][:200]}", flush=True)
        else:
            ph = r["phase_s"]
            print(
                f"{scene:9s} {att:9s} {setting:13s} {b:5d} {r['env_steps_per_s'] / 1e3:8.1f}k "
                f"{r['gflop_per_env_step']:8.3f} {r['achieved_tflop_s']:7.1f} {r['mb_per_env_step']:6.1f} "
                f"{r['achieved_tb_s']:5.2f} {ph['rollout']:7.3f} {ph['gae']:6.3f} "
                f"{ph['epochs']:7.3f} {r['compile_and_first_call_s']:6.0f}s",
                flush=True,
            )
        rows.append(r)
        save()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
