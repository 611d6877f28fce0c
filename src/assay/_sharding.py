"""Spreading a batch of simulations over the host's devices."""

from __future__ import annotations

from typing import Any

import jax
from jax.sharding import AxisType, NamedSharding, PartitionSpec


def shard_batch(tree: Any) -> Any:
    """Place a batch (leading axis) across all devices, when there are several and it divides.

    With `XLA_FLAGS=--xla_force_host_platform_device_count=<cores>` (as the `assay` command
    sets) each CPU core is a device, and a jitted function of the sharded batch runs on all of
    them. The values are unchanged; with one device, or a batch that does not divide evenly,
    the tree is returned as it is.
    """
    devices = jax.devices()
    leaves = jax.tree_util.tree_leaves(tree)
    if len(devices) < 2 or not leaves or leaves[0].shape[0] % len(devices):
        return tree
    mesh = jax.make_mesh((len(devices),), ("batch",), axis_types=(AxisType.Auto,))
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec("batch")))
