"""What the project's Pallas kernels share: one flat grid under ``jax.vmap``, Triton's options, power-of-two
block sizes, and where a kernel is the default (``one_gpu``).

Pallas's own batching rule adds a grid axis per ``vmap`` level; CUDA's y and z grid axes stop at 65,535
programs. A kernel whose leading axis is a batch of independent members instead takes every ``vmap`` axis
folded into that leading axis (``fold_batch_into_grid``), so its grid stays one flat x axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["fold_batch_into_grid", "is_pow2", "one_gpu", "pow2", "triton_options"]


def pow2(n: int) -> int:
    """The smallest power of two >= ``n`` (1 for ``n`` <= 1): Triton's block shapes are powers of two."""
    return 1 << max(0, (n - 1).bit_length())


def is_pow2(n: int) -> bool:
    return n >= 1 and not n & (n - 1)


def one_gpu(backend: str | None = None) -> bool:
    """Whether ``backend`` (default: the one JAX runs on now) is a GPU and JAX sees one device: where the
    project's Pallas kernels are the defaults ('auto'). On a CPU they only interpret; over several GPUs their
    custom calls are not partitioned by GSPMD (not measured)."""
    return (backend or jax.default_backend()) == "gpu" and jax.device_count() == 1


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
