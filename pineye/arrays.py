"""Host data onto the device without compiling anything.

In this JAX, ``jnp.asarray`` of host data (a numpy array, a list, a Python float) runs a small
compiled program for each shape and dtype (``jit(stage)``, ``convert_element_type``), and so
do ``jnp.zeros`` and ``jnp.full``; a fresh process compiles each of them or reads it from its
compilation cache (10-20 ms apiece). :func:`device_array` puts host data on the device as a
buffer (``jax.device_put`` of the numpy array: no program), and returns a JAX array or tracer
as it is (``jnp.asarray`` only to change its dtype), so the pytree builders (patient loading, force laws, curves) cost no
compilation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def device_array(x, dtype=float) -> jax.Array:
    """``x`` as a JAX array of ``dtype`` (float: float64 in pineye; None: numpy's own, e.g.
    int64 for a Python int): a device buffer for host data, ``jnp.asarray`` for a JAX array
    or a tracer."""
    if isinstance(x, jax.Array):  # as it is when it has the dtype (a call costs no dispatch)
        return x if dtype is None or x.dtype == np.dtype(dtype) else jnp.asarray(x, dtype)
    return jax.device_put(np.asarray(x, dtype=dtype))
