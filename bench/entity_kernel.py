"""The agent-to-entity path alone: the XLA form against the fused Pallas kernels, forward and backward.

Over a PPO minibatch's worth of envs (coverage-30: 4096 samples x 30 agents x 30 entities of 2 features, D =
128, 4 heads), vmapped over the envs with the weights shared, as in training: the time of a jitted forward and
of a jitted gradient of every input (a random linear functional of the output, so forward + backward), and
XLA's cost-analysis "bytes accessed" of each program (per env, in KB; on the GPU a Pallas kernel counts as its
operands and outputs, in interpret mode as the interpreter's loop, which says nothing). Ops:

- ``logits``: ``encoded_logits`` (entity encoder, then ``qk . x``);
- ``pool``: ``encoded_pool`` (entity encoder, then ``w . x``);
- ``attention``: the network's pattern, logits / sqrt(dh), a softmax, the pool (two kernels per pass).

Rows: ``xla`` (the jnp reference, ``precision`` HIGHEST as the kernels' default), ``xla-default`` (the same at
the backend's default precision: TF32 dots on a recent GPU), and ``pallas p<pairs> k<blocks> w<warps>
s<stages> <precision>`` for every setting asked for (a setting Triton refuses, say for shared memory, is an
ERROR row; the others still run). Speed is the GPU's question; on a CPU the Pallas rows run in
interpret mode (``--interpret``; slow, off by default there): check the script with ``--samples 8``. Prints a
table, writes JSON (after every row). Example (one GPU):

    python bench/entity_kernel.py --samples 4096 --pairs 64 128 256 --warps 4 8 --stages 1 3 \
        --precisions highest tf32x3
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from benchlib import Rows, cost, time_call

from swarm_mjx.nn.entity_pallas import (
    PRECISIONS,
    encoded_logits,
    encoded_logits_reference,
    encoded_pool,
    encoded_pool_reference,
)

OPS = ("logits", "pool", "attention")


def _program(op: str, logits_fn, pool_fn, heads: int, width: int):
    """``f(e, w1, b1, w2, b2, y) -> out`` over a batch of envs (vmapped, weights shared)."""

    def one(e, w1, b1, w2, b2, y):
        if op == "logits":
            return logits_fn(e, w1, b1, w2, b2, y)
        if op == "pool":
            return pool_fn(e, w1, b1, w2, b2, y)
        logits = logits_fn(e, w1, b1, w2, b2, y) / math.sqrt(width // heads)
        return pool_fn(e, w1, b1, w2, b2, jax.nn.softmax(logits, axis=-1))

    return jax.vmap(one, in_axes=(0, None, None, None, None, 0))


def measure(op: str, name: str, fns, args, c, heads: int, width: int, repeat: int) -> dict:
    f = _program(op, *fns, heads, width)
    fwd = jax.jit(f)
    grad = jax.jit(jax.grad(lambda *a: jnp.sum(c * f(*a)), argnums=tuple(range(6))))
    envs = args[0].shape[0]
    # Progress as it goes: on 2026-12-22 (an H100) the first kernel row gave nothing in 60 s, which cannot tell
    # a long Triton compile from a slow or hung kernel.
    t0 = time.perf_counter()
    print(f"  {op} {name}: the forward (compiled on its first call)", flush=True)
    forward_ms = time_call(fwd, *args, repeat=repeat) * 1e3
    print(f"  {op} {name}: forward {forward_ms:.2f} ms at +{time.perf_counter() - t0:.0f}s; the gradient", flush=True)
    grad_ms = time_call(grad, *args, repeat=repeat) * 1e3
    print(f"  {op} {name}: gradient {grad_ms:.2f} ms at +{time.perf_counter() - t0:.0f}s", flush=True)
    return {
        "op": op,
        "impl": name,
        "envs": envs,
        "forward_ms": forward_ms,
        "grad_ms": grad_ms,
        "forward_kb_per_env": cost(fwd, *args)[1] / envs / 1e3,
        "grad_kb_per_env": cost(grad, *args)[1] / envs / 1e3,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=4096, help="minibatch samples (envs)")
    p.add_argument("--n-agents", type=int, default=30)
    p.add_argument("--n-entities", type=int, default=30)
    p.add_argument("--features", type=int, default=2)
    p.add_argument("--width", type=int, default=128, help="D, the encodings' width")
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--ops", nargs="+", default=list(OPS), choices=OPS)
    p.add_argument("--pairs", nargs="+", type=int, default=[64, 128])
    p.add_argument("--blocks", nargs="+", type=int, default=[8])
    p.add_argument("--warps", nargs="+", type=int, default=[4, 8])
    p.add_argument("--stages", nargs="+", type=int, default=[3, 1], help="Triton pipelining stages (3: Pallas's)")
    p.add_argument("--precisions", nargs="+", default=["highest"], choices=list(PRECISIONS))
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--interpret", action="store_true", help="run the Pallas rows in interpret mode (a CPU)")
    p.add_argument("--out", type=Path, default=Path("bench/results/entity_kernel.json"))
    args = p.parse_args()
    on_gpu = jax.default_backend() == "gpu"
    table = Rows(args)
    rng = np.random.default_rng(0)
    b, n, m, f, d, h = args.samples, args.n_agents, args.n_entities, args.features, args.width, args.heads

    def arr(*shape, scale=1.0):
        return jnp.asarray(scale * rng.standard_normal(shape), jnp.float32)

    e = arr(b, n, m, f)
    weights = (arr(f, d), arr(d, scale=0.1), arr(d, d, scale=d**-0.5), arr(d, scale=0.1))
    ys = {"logits": arr(b, n, h, d), "pool": jax.nn.softmax(arr(b, n, h, m), -1), "attention": arr(b, n, h, d)}
    cots = {"logits": arr(b, n, h, m), "pool": arr(b, n, h, d), "attention": arr(b, n, h, d)}

    def reference(precision):
        return (
            lambda *a: encoded_logits_reference(*a, precision=precision),
            lambda *a: encoded_pool_reference(*a, precision=precision),
        )

    # The kernels' rows first: on a GPU the XLA forms' compilation (autotuning) can take a call's whole step limit
    # (no row came back within 70 s on 2026-12-21), and a step cut at its limit should still have the kernels'.
    impls = []
    if on_gpu or args.interpret:
        for prec in args.precisions:
            for pairs in args.pairs:
                for blocks in args.blocks:
                    for warps in args.warps:
                        for stages in args.stages:
                            kw = {"pairs": pairs, "blocks": blocks, "num_warps": warps, "num_stages": stages}
                            kw |= {"precision": prec, "interpret": True if args.interpret else None}
                            fns = (
                                lambda *a, kw=kw: encoded_logits(*a, **kw),
                                lambda *a, kw=kw: encoded_pool(*a, **kw),
                            )
                            impls.append((f"pallas p{pairs} k{blocks} w{warps} s{stages} {prec}", fns))
    impls += [("xla", reference(jax.lax.Precision.HIGHEST)), ("xla-default", reference(None))]

    print(f"{'op':9s} {'impl':34s} {'fwd ms':>8s} {'grad ms':>8s} {'fwd KB/env':>10s} {'grad KB/env':>11s}")
    for op in args.ops:
        for name, fns in impls:
            table.add(
                {"op": op, "impl": name},
                f"{op:9s} {name:34s}",
                lambda r: (
                    f"{r['forward_ms']:8.2f} {r['grad_ms']:8.2f} {r['forward_kb_per_env']:10.1f} "
                    f"{r['grad_kb_per_env']:11.1f}"
                ),
                measure,
                op,
                name,
                fns,
                (e, *weights, ys[op]),
                cots[op],
                h,
                d,
                args.repeat,
            )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
