"""pineye.parallel: a vmapped function with its batch split over the CPU devices gives what
the plain vmap gives, lane for lane, whatever the batch size (padded to a multiple of the
device count) and whichever arguments are shared."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pineye.model  # noqa: F401  (the CPU devices, float64)
from pineye.parallel import cpu_devices, vmap_over_devices


def _lane(x, shared, pair):
    """A lane with a data-dependent loop (as the planners' while loops are)."""
    a, b = pair

    def body(state):
        v, k = state
        return 0.5 * (v + shared / v), k + 1

    v, k = jax.lax.while_loop(lambda s: jnp.abs(s[0] ** 2 - shared) > 1e-12 * shared,
                              body, (x, 0))
    return {"root": v * a, "steps": k, "sum": jnp.sum(b) + x}


@pytest.mark.parametrize("n", [1, 2, 5, 8])
def test_same_lanes_as_vmap(n):
    rng = np.random.default_rng(n)
    x = jnp.asarray(rng.uniform(0.5, 40.0, n))
    pair = (jnp.asarray(rng.uniform(1, 2, n)), jnp.asarray(rng.normal(size=(n, 3))))
    split = jax.jit(vmap_over_devices(_lane, (0, None, 0)))(x, 7.0, pair)
    plain = jax.jit(jax.vmap(_lane, in_axes=(0, None, 0)))(x, 7.0, pair)
    for key in plain:
        assert split[key].shape == plain[key].shape == (n,)
        np.testing.assert_array_equal(np.asarray(split[key]), np.asarray(plain[key]))


def test_devices_are_the_cpu():
    assert len(cpu_devices()) >= 1 and all(d.platform == "cpu" for d in cpu_devices())


def test_bad_axes_and_sizes_named():
    with pytest.raises(ValueError, match="0 or None"):
        vmap_over_devices(_lane, (1, None, 0))
    if len(cpu_devices()) > 1:
        with pytest.raises(ValueError, match="batch size"):
            jax.jit(vmap_over_devices(lambda a, b: a + b, (0, 0)))(jnp.ones(3), jnp.ones(4))
