"""Data-parallel training over a device mesh, with JAX's own sharding machinery.

The environments' batch axis is sharded over the mesh axis ``"data"``; parameters, optimiser state and
PRNG keys are replicated. The jitted update is unchanged: XLA propagates the shardings, so each device
steps its share of the environments and the loss's mean over the batch becomes a cross-device reduction
(the gradients are averaged across devices by construction). With the same total batch, a k-device
update equals the one-device update up to floating-point reduction order.

Several hosts: call ``jax.distributed.initialize()`` (coordinator address, process count and id from the
cluster's environment) before anything else touches JAX; ``jax.devices()`` then lists every host's
devices and the same code shards over all of them.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from swarm_mjx.ppo import RunnerState


def data_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh named ``"data"`` over the first ``num_devices`` devices (default: all)."""
    devices = jax.devices()
    n = len(devices) if num_devices is None else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"num_devices must lie in [1, {len(devices)}] (the devices JAX sees), got {n}")
    return Mesh(np.array(devices[:n]), ("data",))


def shard_runner(runner: RunnerState, mesh: Mesh, num_envs: int, batch_axis: int = 0) -> RunnerState:
    """Place ``runner`` on ``mesh``: env-state leaves split along ``batch_axis`` (1 when a seed axis leads),
    everything else replicated. ``num_envs`` must be divisible by the mesh size."""
    k = mesh.devices.size
    if num_envs % k:
        raise ValueError(f"num_envs ({num_envs}) must be divisible by the number of devices ({k})")
    replicated = NamedSharding(mesh, PartitionSpec())
    split = NamedSharding(mesh, PartitionSpec(*([None] * batch_axis), "data"))

    def env_leaf(x):
        batched = np.ndim(x) > batch_axis and np.shape(x)[batch_axis] == num_envs
        return jax.device_put(x, split if batched else replicated)

    put = lambda tree: jax.tree.map(lambda x: jax.device_put(x, replicated), tree)
    return RunnerState(
        params=put(runner.params),
        opt_state=put(runner.opt_state),
        env_state=jax.tree.map(env_leaf, runner.env_state),
        key=put(runner.key),
        update=put(runner.update),
    )
