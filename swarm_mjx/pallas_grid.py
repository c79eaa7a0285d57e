"""What the project's Pallas kernels share: one flat grid under ``jax.vmap``, and Triton's options.

Pallas's own batching rule adds a grid axis per ``vmap`` level; CUDA's y and z grid axes stop at 65,535
programs. A kernel whose leading axis is a batch of independent members instead takes every ``vmap`` axis
folded into that leading axis (``fold_batch_into_grid``), so its grid stays one flat x axis.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["fold_batch_into_grid", "triton_options"]


def fold_batch_into_grid(call, n_out: int):
    """A ``jax.custom_batching.custom_vmap`` rule for ``call`` (arguments and outputs with a leading member
    axis): every batch axis folded into that axis (arguments not batched are broadcast), the outputs unfolded.
    Register it with ``call.def_vmap(fold_batch_into_grid(call, n_out))``."""

    def rule(axis_size, in_batched, *args):
        args = [
            a if batched else jnp.broadcast_to(a, (axis_size, *a.shape))
            for a, batched in zip(args, in_batched, strict=True)
        ]
        outs = call(*(a.reshape(-1, *a.shape[2:]) for a in args))
        return tuple(o.reshape(axis_size, -1, *o.shape[1:]) for o in outs), (True,) * n_out

    return rule


def triton_options(interpret: bool, num_warps: int) -> dict:
    """``pallas_call`` keyword arguments for the compiled (Triton) path; none in interpret mode."""
    if interpret:
        return {}
    from jax.experimental.pallas import triton as plgpu  # noqa: PLC0415 -- the GPU path only

    return {"compiler_params": plgpu.CompilerParams(num_warps=num_warps)}
