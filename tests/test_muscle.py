import jax
import jax.numpy as jnp
import numpy as np
import pytest

from importlib import resources

from pineye.model.muscle import DEFAULT_CURVES_FILE, hermite_curve, load_curves, muscle_tension

CURVES = load_curves()  # the default: the dense OpenSim table
SPARSE = load_curves(resources.files("pineye.data").joinpath("force_length_millard2012_upat.csv"))
ACTIVE_TABLE = {0.55: 0, 0.60: 0.117, 0.70: 0.400, 0.80: 0.640, 0.8765: 0.823, 0.90: 0.879,
                1.00: 1, 1.20: 0.821, 1.40: 0.536, 1.60: 0.250, 1.80: 0}
PASSIVE_TABLE = {0.8765: 0.0085, 0.90: 0.0136, 1.00: 0.053, 1.20: 0.368, 1.40: 1,
                 1.60: 1.690, 1.80: 2.379}


@pytest.mark.parametrize("l,f", ACTIVE_TABLE.items())
def test_active_curve_meets_reference_values(l, f):
    # the sparse table passes through the 3-decimal reference values exactly; the default
    # (dense, OpenSim's own values) rounds to them
    assert float(SPARSE.active(jnp.asarray(l))) == pytest.approx(f, abs=1e-12)
    assert float(CURVES.active(jnp.asarray(l))) == pytest.approx(f, abs=6e-4)


@pytest.mark.parametrize("l,f", PASSIVE_TABLE.items())
def test_passive_curve_meets_reference_values(l, f):
    assert float(SPARSE.passive(jnp.asarray(l))) == pytest.approx(f, abs=1e-12)
    assert float(CURVES.passive(jnp.asarray(l))) == pytest.approx(f, abs=6e-4)


def test_default_curves_are_the_dense_opensim_table():
    assert DEFAULT_CURVES_FILE == "force_length_millard2012_upat_dense.csv"
    assert CURVES.active.x.shape[0] > 100


def test_anchor_points():
    assert float(CURVES.active(0.55)) == 0 and float(CURVES.active(1.8)) == 0
    assert float(CURVES.active(1.0)) == 1
    assert float(jnp.max(CURVES.active(jnp.linspace(0.4, 2.0, 2001)))) == pytest.approx(1.0)
    for l in (0.3, 0.5, 0.7, 0.82):
        assert float(CURVES.passive(l)) == 0.0 or l > 0.82
    assert float(CURVES.passive(1.4)) == 1.0


def test_active_is_zero_outside_its_range():
    for l in (0.0, 0.3, 0.549, 1.81, 2.5):
        assert float(CURVES.active(l)) == 0.0


def test_curves_are_c1_everywhere():
    """Left and right derivatives agree at every knot (and the zero extensions); all knots
    of a curve in one compiled, vmapped derivative (one eager gradient per knot took a
    minute for the dense table's 449 knots)."""
    eps = 1e-9
    for curve in (CURVES.active, CURVES.passive):
        d = jax.jit(jax.vmap(jax.grad(lambda x, c=curve: c(x))))
        knots = jnp.asarray(curve.x)
        left, right = np.asarray(d(knots - eps)), np.asarray(d(knots + eps))
        assert len(left) == len(np.asarray(curve.x)) > 3
        np.testing.assert_allclose(left, right, rtol=0, atol=1e-5)


def test_passive_curve_monotone_and_linear_beyond_table():
    ls = jnp.linspace(0.8, 2.2, 500)
    f = np.asarray(CURVES.passive(ls))
    assert np.all(np.diff(f) >= -1e-15)
    slope = (float(CURVES.passive(2.2)) - float(CURVES.passive(2.0))) / 0.2
    assert slope == pytest.approx(float(CURVES.passive.slope[-1]))


def test_tension_is_hill_static_law():
    l = jnp.asarray(0.9)
    F = muscle_tension(SPARSE, l, 0.3, 1.5, 1.2)
    assert float(F) == pytest.approx(1.5 * (0.879 * 0.3 + 1.2 * 0.0136))


def test_curve_set_is_swappable(tmp_path):
    f = tmp_path / "curves.csv"
    f.write_text("curve,l,f\nactive,0.5,0\nactive,1.0,1\nactive,1.5,0\n"
                 "passive,1.0,0\npassive,1.2,0.5\npassive,1.5,2\n")
    c = load_curves(f)
    assert float(c.active(1.0)) == 1.0
    assert c.active_range == (0.5, 1.5)


def test_bad_curve_file(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("curve,l,f\nactive,0.5,0.2\nactive,1.0,1\nactive,1.5,0\n"
                 "passive,1.0,0\npassive,1.2,0.5\npassive,1.5,2\n")
    with pytest.raises(ValueError, match="active curve must be 0"):
        load_curves(f)
    with pytest.raises(ValueError, match="strictly increasing"):
        hermite_curve([0, 0, 1], [0, 1, 0], True, True)


def _searched(curve, xq):
    """The curve by the all-knot search (the lookup before the O(1) cells): the reference."""
    x, y, m = curve.x, curve.y, curve.slope
    xc = jnp.clip(xq, x[0], x[-1])
    i = jnp.clip(jnp.searchsorted(x, xc, side="right", method="compare_all") - 1, 0,
                 x.shape[0] - 2)
    h = x[i + 1] - x[i]
    t = (xc - x[i]) / h
    inside = ((1 + 2 * t) * (1 - t) ** 2 * y[i] + t * (1 - t) ** 2 * h * m[i]
              + t**2 * (3 - 2 * t) * y[i + 1] + t**2 * (t - 1) * h * m[i + 1])
    below = y[0] + m[0] * (xq - x[0])
    above = y[-1] + m[-1] * (xq - x[-1])
    return jnp.where(xq < x[0], below, jnp.where(xq > x[-1], above, inside))


def _dense_samples(x):
    """200,001 points over and beyond the knots, every knot, and its neighbouring floats."""
    x = np.asarray(x)
    grid = np.linspace(x[0] - 0.1, x[-1] + 0.1, 200_001)
    return jnp.asarray(np.concatenate([grid, x, np.nextafter(x, -np.inf),
                                       np.nextafter(x, np.inf)]))


_lookup_and_search = jax.jit(lambda c, xq: (
    jax.vmap(jax.value_and_grad(c))(xq), jax.vmap(jax.value_and_grad(lambda v: _searched(c, v)))(xq)))


@pytest.mark.parametrize("table", ["dense", "sparse", "uneven"])
@pytest.mark.parametrize("which", ["active", "passive"])
def test_constant_time_lookup_is_the_searched_curve(table, which):
    # the O(1) cell lookup gives the knot search's curve: values and slopes to 1e-12, on dense
    # samples, at every knot and at the floats next to it
    if table == "uneven":
        rng = np.random.default_rng(3)
        x = np.sort(np.concatenate([[0.5, 1.9], rng.uniform(0.5, 1.9, 60)]))
        curve = hermite_curve(x, np.sin(3 * x) + 2, clamp_start=False, clamp_end=False)
    else:
        curve = getattr(CURVES if table == "dense" else SPARSE, which)
    xq = _dense_samples(curve.x)
    (v, d), (v_ref, d_ref) = _lookup_and_search(curve, xq)
    assert float(jnp.max(jnp.abs(v - v_ref))) <= 1e-12
    assert float(jnp.max(jnp.abs(d - d_ref))) <= 1e-12 * max(1.0, float(jnp.max(jnp.abs(d_ref))))
    # and the segments are the searched ones wherever x is not a knot's neighbour
    i_ref = np.clip(np.searchsorted(np.asarray(curve.x), np.asarray(xq[:200_001]), "right") - 1,
                    0, curve.x.shape[0] - 2)
    xc = jnp.clip(xq[:200_001], curve.x[0], curve.x[-1])
    assert np.array_equal(np.asarray(jax.jit(curve.segment)(xc)), i_ref)
