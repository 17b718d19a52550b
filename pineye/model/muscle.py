r"""Hill-type extraocular muscle: force-length curves and static force.

A muscle of maximal isometric force :math:`F_{max}` (N), optimal fibre length
:math:`l_{opt}` (m) and rigid tendon of slack length :math:`l_T` (m), whose path
(origin -> pulley -> insertion) has length :math:`L` (m), has the normalised fibre length

.. math:: \tilde l = (L - l_T) / l_{opt}

and, statically (force-velocity factor :math:`f_V = 1`), the tension (N)

.. math:: F = F_{max} \, (f_A(\tilde l)\, a + s_P\, f_P(\tilde l)), \qquad a \in [0, 1],

with :math:`s_P` the passive-force scale of the patient (1 nominal).

The curves :math:`f_A` (active) and :math:`f_P` (passive) are shape-preserving cubic
Hermite interpolants (Fritsch-Carlson slopes, C1) through tabulated knots, so that the
published anchor values are met exactly and any other published curve set can be dropped in
as a CSV file of knots (see :func:`load_curves`). Where a curve meets zero at an end of its
table the end slope is set to zero, so that it joins the zero extension with C1 continuity;
the passive curve continues linearly beyond its last knot (constant stiffness, as in
Millard 2012's passive curve).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..datafiles import bundled_text, commented_csv_rows
from ..errors import InputError

# The dense table (every 0.005 l_opt, tabulated from OpenSim 4.6's Millard 2012 curves; its
# header gives the provenance): the sparse 11-knot table is off by up to 2.5 % (f_A) and
# 4.6 % (f_P) between knots.
DEFAULT_CURVES_FILE = "force_length_millard2012_upat_dense.csv"


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class HermiteCurve:
    """A C1 piecewise-cubic curve y(x) given by knots, values and slopes.

    Outside ``[x[0], x[-1]]`` it continues as a straight line with the end slope (which is
    zero where the curve was clamped to zero there).
    """

    x: jax.Array
    y: jax.Array
    slope: jax.Array

    def __call__(self, xq: jax.Array) -> jax.Array:
        x, y, m = self.x, self.y, self.slope
        xc = jnp.clip(xq, x[0], x[-1])
        # compare_all: a dozen knots are compared at once (the default scan is a loop in XLA)
        i = jnp.clip(jnp.searchsorted(x, xc, side="right", method="compare_all") - 1, 0,
                     x.shape[0] - 2)
        h = x[i + 1] - x[i]
        t = (xc - x[i]) / h
        h00 = (1 + 2 * t) * (1 - t) ** 2
        h10 = t * (1 - t) ** 2
        h01 = t**2 * (3 - 2 * t)
        h11 = t**2 * (t - 1)
        inside = h00 * y[i] + h10 * h * m[i] + h01 * y[i + 1] + h11 * h * m[i + 1]
        below = y[0] + m[0] * (xq - x[0])
        above = y[-1] + m[-1] * (xq - x[-1])
        return jnp.where(xq < x[0], below, jnp.where(xq > x[-1], above, inside))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ForceLengthCurves:
    """Active and passive normalised force-length curves, and their valid range.

    ``active_range`` is the fibre-length interval (in units of l_opt) over which the active
    curve is defined as non-zero; a muscle resting outside it cannot hold a gaze.
    """

    active: HermiteCurve
    passive: HermiteCurve

    @property
    def active_range(self) -> tuple[float, float]:
        return float(self.active.x[0]), float(self.active.x[-1])


def _fritsch_carlson_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Monotonicity-preserving knot slopes (Fritsch & Carlson 1980)."""
    h = np.diff(x)
    delta = np.diff(y) / h
    m = np.zeros_like(y)
    for k in range(1, len(x) - 1):
        if delta[k - 1] * delta[k] > 0:
            w1 = 2 * h[k] + h[k - 1]
            w2 = h[k] + 2 * h[k - 1]
            m[k] = (w1 + w2) / (w1 / delta[k - 1] + w2 / delta[k])
    m[0], m[-1] = delta[0], delta[-1]
    return m


def hermite_curve(x, y, clamp_start: bool, clamp_end: bool) -> HermiteCurve:
    """Build a C1 Hermite curve through knots; ``clamp_*`` sets that end's slope to zero."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or len(x) < 3 or np.any(np.diff(x) <= 0):
        raise InputError("curve knots need at least three strictly increasing x values")
    m = _fritsch_carlson_slopes(x, y)
    if clamp_start:
        m[0] = 0.0
    if clamp_end:
        m[-1] = 0.0
    return HermiteCurve(jnp.asarray(x), jnp.asarray(y), jnp.asarray(m))


def load_curves(path: str | Path | None = None) -> ForceLengthCurves:
    """Read a force-length curve set from a CSV of ``curve,l,f`` rows (``#`` comments).

    The active curve must start and end at zero force (it is clamped there); the passive
    curve must start at zero (clamped) and is extended linearly beyond its last knot.
    """
    if path is None:
        text = bundled_text(DEFAULT_CURVES_FILE)
    else:
        from ..inputs import read_user_file

        text = read_user_file(path, "force-length file")
    knots: dict[str, list[tuple[float, float]]] = {"active": [], "passive": []}
    for row in commented_csv_rows(text):
        name = row["curve"].strip()
        if name not in knots:
            raise InputError(f"force-length file {path}: unknown curve {name!r}")
        knots[name].append((float(row["l"]), float(row["f"])))
    for name, pts in knots.items():
        if len(pts) < 3:
            raise InputError(f"force-length file {path}: the {name} curve needs >= 3 knots")
    la, fa = zip(*sorted(knots["active"]))
    lp, fp = zip(*sorted(knots["passive"]))
    if fa[0] != 0 or fa[-1] != 0 or fp[0] != 0:
        raise InputError(
            "force-length file: the active curve must be 0 at both ends, the passive at its start"
        )
    return ForceLengthCurves(
        active=hermite_curve(la, fa, clamp_start=True, clamp_end=True),
        passive=hermite_curve(lp, fp, clamp_start=True, clamp_end=False),
    )


def normalised_fibre_length(path_length_m, tendon_slack_m, optimal_fibre_m):
    """Fibre length over optimal fibre length, rigid tendon (dimensionless)."""
    return (path_length_m - tendon_slack_m) / optimal_fibre_m


def active_factor(curves: ForceLengthCurves, l_norm):
    """f_A(l): active force per unit activation over F_max; zero outside the active range."""
    return curves.active(l_norm)


def passive_factor(curves: ForceLengthCurves, l_norm):
    """f_P(l): passive force over F_max."""
    return curves.passive(l_norm)


def muscle_tension(curves: ForceLengthCurves, l_norm, activation, f_max_n, passive_scale):
    """Static Hill tension in N: F_max (f_A(l) a + s_P f_P(l))."""
    return f_max_n * (active_factor(curves, l_norm) * activation
                      + passive_scale * passive_factor(curves, l_norm))
