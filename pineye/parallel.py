r"""A batch split across the host's CPU cores: ``vmap`` over a mesh of CPU devices.

XLA runs one compiled program on one CPU device with one thread per while loop: a vmapped
plan of 1,000 eyes (its loops stepping every lane until the last one converges) keeps about
one core busy on a 2-core machine. With the CPU split into devices (:mod:`pineye.model` asks
XLA for one per core it may use, ``--xla_force_host_platform_device_count``, unless
``XLA_FLAGS`` names that flag already), :func:`vmap_over_devices` runs the vmapped function
as ``shard_map`` over a 1-D mesh of those devices: each device takes a contiguous slice of
the batch and runs its own loops on it (no communication between them), so each loop runs
until the last lane *of its slice* converges. Every lane computes exactly what it computes
under a plain ``vmap`` (the same operations on the same numbers; measured: the recessions of
a 1,000-eye cohort agree to 3e-14 mm), so results do not depend on the number of devices.

A batch whose size is not a multiple of the device count is padded by repeating its last
element (those lanes are computed and dropped). With one device (a 1-core machine, or JAX
started before pineye's model set the flag) it is a plain ``vmap``.
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

#: the mesh axis the batch is split over
BATCH_AXIS = "batch"


@lru_cache(maxsize=1)
def cpu_devices() -> tuple:
    """The process's CPU devices (one per core pineye asked XLA for; see module docstring)."""
    return tuple(jax.devices("cpu"))


@lru_cache(maxsize=1)
def _mesh():
    return jax.sharding.Mesh(np.array(cpu_devices()), (BATCH_AXIS,))


def _pad(x, pad: int):
    """x with its last element along axis 0 repeated ``pad`` more times."""
    return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x


def vmap_over_devices(fn, in_axes):
    """``jax.vmap(fn, in_axes)`` with the batch split over the CPU devices (module
    docstring). ``in_axes``: a tuple with one entry per positional argument, 0 (the argument,
    a pytree, is batched along its leading axis) or None (shared by every lane). Outputs are
    batched along their leading axis, as ``vmap``'s. Call it inside ``jax.jit`` (the padding
    and the split are traced with the shapes)."""
    in_axes = tuple(in_axes)
    if any(a not in (0, None) for a in in_axes):
        raise ValueError(f"in_axes entries must be 0 or None, got {in_axes}")
    batched = jax.vmap(fn, in_axes=in_axes)

    def run(*args):
        devices = len(cpu_devices())
        if devices == 1:
            return batched(*args)
        n = {jax.tree.leaves(x)[0].shape[0] for x, a in zip(args, in_axes)
             if a == 0 and jax.tree.leaves(x)}
        if len(n) != 1:
            raise ValueError(f"batched arguments disagree on the batch size: {sorted(n)}")
        n = n.pop()
        pad = (-n) % devices
        padded = tuple(jax.tree.map(lambda x: _pad(x, pad), x) if a == 0 else x
                       for x, a in zip(args, in_axes))
        spec = jax.sharding.PartitionSpec
        split = jax.shard_map(batched, mesh=_mesh(),
                              in_specs=tuple(spec(BATCH_AXIS) if a == 0 else spec()
                                             for a in in_axes),
                              out_specs=spec(BATCH_AXIS), check_vma=False)
        out = split(*padded)
        return jax.tree.map(lambda x: x[:n], out) if pad else out

    return run
