"""Masked sparsemax and masked softmax: the fixed attention normalisers.

Both map a row of logits ``x`` (with a boolean ``mask`` of allowed entries) onto the probability simplex
over the allowed entries. Masked entries get exactly zero weight and exactly zero gradient, and a row
with no allowed entry maps to all zeros (not NaN): an agent with no neighbour under some relation simply
receives no message.

Sparsemax (Martins & Astudillo, 2016) is the Euclidean projection onto the simplex,
``argmin_{p in simplex} ||p - x||^2 = max(x - tau, 0)``, computed in closed form from the sorted logits.
Its Jacobian is ``diag(s) - s s^T / |S|`` with ``s`` the support indicator; it is supplied as a
``jax.custom_jvp`` so that differentiating never goes through the sort (and works in forward and
reverse mode, under jit and vmap).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["masked_softmax", "sparsemax"]


def _fill_value(dtype: jnp.dtype) -> jax.Array:
    """A finite stand-in for -inf: sorts below any real logit but never enters arithmetic as -inf."""
    return jnp.asarray(jnp.finfo(dtype).min, dtype)


def _prepare(x: jax.Array, mask: jax.Array | None, axis: int) -> tuple[jax.Array, jax.Array]:
    """Cast to a float dtype, broadcast the mask, and move ``axis`` last."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.float32)
    if mask is None:
        mask = jnp.ones(x.shape, bool)
    mask = jnp.broadcast_to(jnp.asarray(mask, bool), x.shape)
    return jnp.moveaxis(x, axis, -1), jnp.moveaxis(mask, axis, -1)


# Rows up to this length find the threshold by pairwise comparison instead of a sort: d^2 elementwise work
# that fuses into one reduction, where a sort is a separate kernel with its own memory round trip.
PAIRWISE_MAX_D = 64


def _sparsemax_forward(x: jax.Array, mask: jax.Array) -> jax.Array:
    """Sparsemax over the last axis, restricted to ``mask``. Shapes ``[..., d]`` -> ``[..., d]``."""
    fill = _fill_value(x.dtype)
    # Shift by the allowed maximum (sparsemax is translation invariant): keeps float32 exact for large
    # logits such as [1e9, 1e9 + 1], and makes every allowed value <= 0.
    x_max = jnp.max(jnp.where(mask, x, fill), axis=-1, keepdims=True)
    z = jnp.where(mask, x - jax.lax.stop_gradient(x_max), fill)
    if x.shape[-1] <= PAIRWISE_MAX_D:
        tau = _threshold_pairwise(z, mask)
    else:
        tau = _threshold_sorted(z, mask)
    return jnp.where(mask, jnp.maximum(z - tau, 0), 0).astype(x.dtype)


def _threshold_sorted(z: jax.Array, mask: jax.Array) -> jax.Array:
    """The threshold ``tau [..., 1]`` from the sorted shifted logits ``z`` (masked entries hold the fill)."""
    d = z.shape[-1]
    n_allowed = jnp.sum(mask, axis=-1, keepdims=True)
    z_sorted = -jnp.sort(-z, axis=-1)  # descending; masked entries (fill) sort last
    k = jnp.arange(1, d + 1, dtype=z.dtype)
    # Positions past the allowed count hold fill values: zero them so the cumulative sum stays finite.
    in_allowed = k <= n_allowed
    z_sorted = jnp.where(in_allowed, z_sorted, 0)
    cumsum = jnp.cumsum(z_sorted, axis=-1)
    # The support condition 1 + k z_(k) > sum_{j<=k} z_(j) holds exactly for k = 1..k*; counting it is
    # robust to rounding near ties, where an argmax over a nearly flat condition is not.
    in_support = (1 + k * z_sorted > cumsum) & in_allowed
    support_size = jnp.sum(in_support, axis=-1, keepdims=True)
    safe_size = jnp.maximum(support_size, 1)  # an all-masked row has an empty support
    return (jnp.take_along_axis(cumsum, safe_size - 1, axis=-1) - 1) / safe_size.astype(z.dtype)


def _threshold_pairwise(z: jax.Array, mask: jax.Array) -> jax.Array:
    """The same threshold without a sort: entry i's rank and prefix sum from comparisons with every j.

    ``k_i = #{j allowed: z_j >= z_i}`` and ``S_i = sum of those z_j`` are the sorted position and cumulative
    sum of i's tie group's last member; ``1 + k z - S`` is constant over a tie group, so ``1 + k_i z_i > S_i``
    selects exactly the sorted support. Then ``tau = (sum_support z - 1) / |support|``.
    """
    zi, zj = z[..., :, None], jnp.where(mask, z, 0)[..., None, :]
    above = (zj >= zi) & mask[..., None, :]  # [..., i, j]
    k = jnp.sum(above, axis=-1).astype(z.dtype)
    s = jnp.sum(jnp.where(above, zj, 0), axis=-1)
    in_support = (1 + k * z > s) & mask
    size = jnp.maximum(jnp.sum(in_support, axis=-1, keepdims=True), 1).astype(z.dtype)
    return (jnp.sum(jnp.where(in_support, z, 0), axis=-1, keepdims=True) - 1) / size


@jax.custom_jvp
def _sparsemax_last(x: jax.Array, mask: jax.Array) -> jax.Array:
    return _sparsemax_forward(x, mask)


@_sparsemax_last.defjvp
def _sparsemax_last_jvp(
    primals: tuple[jax.Array, jax.Array], tangents: tuple[jax.Array, jax.Array]
) -> tuple[jax.Array, jax.Array]:
    # J = diag(s) - s s^T / |S|: the tangent restricted to the support, minus its support mean, so the
    # output stays on the simplex and masked / zero entries get no gradient. The mask has no tangent.
    x, mask = primals
    x_dot, _ = tangents
    p = _sparsemax_last(x, mask)
    s = (p > 0).astype(p.dtype)
    size = jnp.maximum(jnp.sum(s, axis=-1, keepdims=True), 1)
    mean = jnp.sum(s * x_dot, axis=-1, keepdims=True) / size
    return p, s * (x_dot - mean)


def sparsemax(x: jax.Array, mask: jax.Array | None = None, axis: int = -1) -> jax.Array:
    """Sparsemax (Euclidean projection onto the simplex) along ``axis``, over allowed entries only.

    Args:
      x: logits, any float dtype, shape ``[..., d, ...]``.
      mask: bool, broadcastable to ``x.shape``; True marks an allowed entry. None allows all.
      axis: the axis that is normalised.

    Returns:
      Weights of ``x``'s shape and dtype: non-negative, summing to 1 over the allowed entries of every
      row along ``axis``, exactly 0 on masked entries and below the threshold; all 0 on a row with no
      allowed entry. Gradients follow the closed-form Jacobian ``diag(s) - s s^T / |S|``.
    """
    x, mask = _prepare(x, mask, axis)
    return jnp.moveaxis(_sparsemax_last(x, mask), -1, axis)


def masked_softmax(x: jax.Array, mask: jax.Array | None = None, axis: int = -1) -> jax.Array:
    """Softmax along ``axis`` over allowed entries only (the dense-attention baseline).

    Args:
      x: logits, shape ``[..., d, ...]``.
      mask: bool, broadcastable to ``x.shape``; True marks an allowed entry. None allows all.
      axis: the axis that is normalised.

    Returns:
      Weights of ``x``'s shape: strictly positive on allowed entries, exactly 0 (with exactly zero
      gradient) on masked ones, all 0 on a row with no allowed entry.
    """
    x, mask = _prepare(x, mask, axis)
    # jax.nn.softmax(where=...) leaves masked entries out of the max and the sum, gives them 0 and no
    # gradient whatever their logit (NaN and inf included), and an all-masked row all zeros.
    return jnp.moveaxis(jax.nn.softmax(x, axis=-1, where=mask), -1, axis)
