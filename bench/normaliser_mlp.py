"""The adaptive normaliser's scalar MLPs alone: the XLA forms against the Pallas kernels, forward and backward.

One of the normaliser's MLPs over a PPO minibatch's worth of elements (coverage-30: 4096 samples x 4 heads x
30 x 30 rows of the agent graph), ``psi`` (d = 2, 64 hidden units) or ``phi`` (d = 1, 16): the time of a jitted
forward and of a jitted value-and-gradient (a cotangent of ones through ``jax.vjp``), and the bandwidth that
would take if the call moved only its inputs and outputs once (``min MB``: x, the output and, for the
gradient, g and g_x). Rows:

- ``pallas b<block> w<warps>``: ``mlp_pallas.relu_mlp_pallas`` at each block size and warp count asked for;
- ``pallas-dot b<block> w<warps> n<blocks>``: the same forward, the backward with ``weight_grads="dot"`` (the
  weight gradients as float32 ``tl.dot``s, one program looping over a group of at most ``n`` blocks, one of
  ``--dot-blocks``; the network's groups are one env each, 29 blocks at coverage-30, where this unbatched call
  splits its elements into groups of ``n`` blocks);
- ``pallas-acc b<block> w<warps> a<acc_block>``: the same forward, the backward with ``weight_grads="acc"``
  (the weight gradients summed elementwise into accumulators of ``acc_block`` elements, one of
  ``--acc-blocks``, over a group and reduced once);
- with ``--layouts hidden``, the ``pallas`` and ``pallas-acc`` rows again with ``layout="hidden"`` (``[K, block]``
  tiles; ``w<warps>h`` in the name);
- ``xla``: ``attention._relu_mlp``, autodiff's backward (stores the hidden layer);
- ``xla-remat``: ``attention.relu_mlp``, the hand-written recomputing backward (``SwarmGNN(remat=True)``).

``--mlps scores`` times the whole normaliser's ``AdaptiveSparsemax.scores`` instead (x: the logits ``[samples,
heads, n, n]`` and a mask, 70% allowed; the gradient in x and every parameter; ``min MB`` counts x, the output
and their cotangents, not the 1-byte mask): ``pallas``, ``pallas-acc`` and ``pallas-dot`` (the three MLP
kernels of ``normaliser_kernel="pallas"``, "pallas-acc" and "pallas-dot"), ``fused r<rows> w<warps>``
(``normaliser_pallas.adaptive_scores_pallas``, one kernel per pass, at each tile height in ``--fused-rows`` and
warp count), ``xla`` and ``xla-remat``. The kernels' rows come first in either mode: on a GPU XLA's autotuning of
the XLA forms' reductions can take minutes (docs/BENCHMARKS.md, 2026-12-20), and a call cut at its limit should
still have the kernels' rows.

Speed is the GPU's question; on a CPU the Pallas rows run in interpret mode (``--interpret``, slow; off by
default there). Prints a table, writes JSON. Example (one GPU):

    python bench/normaliser_mlp.py --samples 4096 --blocks 64 128 256 512 --warps 2 4 8 --dot-blocks 8 29 32
    python bench/normaliser_mlp.py --samples 4096 --mlps scores --fused-rows 4 8 16 --warps 1 2 4 8
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from benchlib import Rows, time_call

from swarm_mjx.nn.attention import AdaptiveSparsemax, _relu_mlp, relu_mlp
from swarm_mjx.nn.mlp_pallas import relu_mlp_pallas
from swarm_mjx.nn.normaliser_pallas import adaptive_scores_pallas

MLPS = {"psi": (2, 64), "phi": (1, 16)}
"""The single MLPs, ``(d, hidden)``; ``--mlps scores`` is the whole normaliser."""


def measure(name: str, mlp, x, w, repeat: int) -> dict:
    fwd = jax.jit(lambda x, *w: mlp(x, *w))

    def grads(x, *w):
        out, vjp = jax.vjp(mlp, x, *w)
        return out, vjp(jnp.ones_like(out))

    t_fwd = time_call(fwd, x, *w, repeat=repeat)
    t_grad = time_call(jax.jit(grads), x, *w, repeat=repeat)
    elems = jax.eval_shape(mlp, x, *w).size  # outputs: one per element for an MLP, per entry for the scores
    fwd_bytes = 4 * (x.size + elems)  # x in, the output out
    grad_bytes = 4 * (2 * x.size + 2 * elems)  # x and g in, the output and g_x out
    return {
        "impl": name,
        "elements": elems,
        "forward_ms": t_fwd * 1e3,
        "grad_ms": t_grad * 1e3,
        "forward_min_tb_s": fwd_bytes / t_fwd / 1e12,
        "grad_min_tb_s": grad_bytes / t_grad / 1e12,
    }


def mlp_impls(args, mlp_name: str, on_cpu: bool, rng) -> tuple[jax.Array, list]:
    """The elements and the ``(name, fn(x, *w), w)`` rows of one MLP."""
    d, k = MLPS[mlp_name]
    shape = (args.samples, args.heads, args.n_agents, args.n_agents, d)
    x = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    w = tuple(jnp.asarray(rng.standard_normal(s), jnp.float32) for s in ((d, k), (k,), (k,)))
    impls = []
    if not on_cpu or args.interpret:
        for block in args.blocks:  # per block and warp count: the three backwards side by side
            for warps in args.warps:
                kw = {"block": block, "num_warps": warps}
                for layout in args.layouts:  # "hidden": [K, block] tiles, named by an "h" after the warps
                    lkw, tag = {**kw, "layout": layout}, "h" if layout == "hidden" else ""
                    impls.append((f"pallas b{block} w{warps}{tag}", partial(relu_mlp_pallas, **lkw)))
                    for a in args.acc_blocks:
                        acc = partial(relu_mlp_pallas, **lkw, weight_grads="acc", acc_block=a)
                        impls.append((f"pallas-acc b{block} w{warps}{tag} a{a}", acc))
                for n in args.dot_blocks:
                    dot = partial(relu_mlp_pallas, **kw, weight_grads="dot", blocks=n)
                    impls.append((f"pallas-dot b{block} w{warps} n{n}", dot))
    impls += [("xla", _relu_mlp), ("xla-remat", relu_mlp)]  # last: see the module's docstring
    return x, [(name, fn, w) for name, fn in impls]


def _effective_weights(m: AdaptiveSparsemax):
    return m.phi1.weights(1), m.phi2.weights(1), m.psi.weights(2), m.gamma()


def scores_impls(args, rng) -> tuple[jax.Array, list]:
    """The logits and the ``(name, fn(x, mask, params), (mask, params))`` rows of ``--mlps scores``, over one set
    of parameters (the mask an argument: a jitted function's captured arrays would be compiled in as constants)."""
    shape = (args.samples, args.heads, args.n_agents, args.n_agents)
    x = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    mask = jnp.asarray(rng.random(shape) < 0.7)
    params = AdaptiveSparsemax().init(jax.random.key(0), x[0], mask[0])

    def module(kernel: str, remat: bool = True):
        m = AdaptiveSparsemax(kernel=kernel, remat=remat)
        return lambda x, mask, p: m.apply(p, x, mask, method=AdaptiveSparsemax.scores)

    def fused(rows: int | None, warps: int):
        def fn(x, mask, p):
            *mlps, gamma = AdaptiveSparsemax().apply(p, method=_effective_weights)
            return adaptive_scores_pallas(x, mask, *mlps, gamma, rows=rows, num_warps=warps)

        return fn

    impls = []
    if jax.default_backend() != "cpu" or args.interpret:
        impls += [(k, module(k)) for k in ("pallas", "pallas-acc", "pallas-dot")]
        for rows in args.fused_rows:
            impls += [(f"fused r{rows} w{warps}", fused(rows, warps)) for warps in args.warps]
    # The XLA forms last: on a GPU XLA's autotuning of their reductions can take minutes (docs/BENCHMARKS.md,
    # 2026-12-20), and a call cut at its limit should still have the kernels' rows.
    impls += [("xla", module("xla", remat=False)), ("xla-remat", module("xla"))]
    return x, [(name, fn, (mask, params)) for name, fn in impls]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=4096, help="minibatch samples (envs); each has heads x n x n rows")
    p.add_argument("--n-agents", type=int, default=30)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--mlps", nargs="+", default=[*MLPS, "scores"], choices=[*MLPS, "scores"])
    p.add_argument("--blocks", nargs="+", type=int, default=[64, 128, 256, 512])
    p.add_argument("--fused-rows", nargs="+", type=int, default=[4, 8, 16], help="rows per tile (--mlps scores)")
    p.add_argument("--warps", nargs="+", type=int, default=[2, 4, 8])
    p.add_argument(
        "--dot-blocks", nargs="*", type=int, default=[32], help="pallas-dot: most blocks a backward program loops over"
    )
    p.add_argument(
        "--acc-blocks", nargs="*", type=int, default=[32], help="pallas-acc: elements per step of the backward's loop"
    )
    p.add_argument(
        "--layouts",
        nargs="+",
        default=["elements"],
        choices=["elements", "hidden"],
        help="the MLP kernels' tiles: [block, K] ('elements') or [K, block] ('hidden': rows named 'w<warps>h')",
    )
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--interpret", action="store_true", help="run the Pallas rows in interpret mode (a CPU)")
    p.add_argument("--out", type=Path, default=Path("bench/results/normaliser_mlp.json"))
    args = p.parse_args()
    on_cpu = jax.default_backend() == "cpu"
    table = Rows(args)
    rng = np.random.default_rng(0)
    head = f"{'mlp':6s} {'impl':24s} {'elements':>10s} {'fwd ms':>8s} {'grad ms':>8s}"
    print(f"{head} {'fwd TB/s':>8s} {'grad TB/s':>9s}")
    for mlp_name in args.mlps:
        if mlp_name == "scores":
            x, impls = scores_impls(args, rng)
        else:
            x, impls = mlp_impls(args, mlp_name, on_cpu, rng)
        for name, fn, w in impls:
            table.add(
                {"mlp": mlp_name, "impl": name},
                f"{mlp_name:6s} {name:24s}",
                lambda r: (
                    f"{r['elements']:10d} {r['forward_ms']:8.2f} {r['grad_ms']:8.2f} "
                    f"{r['forward_min_tb_s']:8.2f} {r['grad_min_tb_s']:9.2f}"
                ),
                measure,
                name,
                fn,
                x,
                w,
                args.repeat,
            )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
