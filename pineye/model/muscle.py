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
from ..arrays import device_array

# The dense table (every 0.005 l_opt, tabulated from OpenSim 4.6's Millard 2012 curves; its
# header gives the provenance): the sparse 11-knot table is off by up to 2.5 % (f_A) and
# 4.6 % (f_P) between knots.
DEFAULT_CURVES_FILE = "force_length_millard2012_upat_dense.csv"


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class HermiteCurve:
    r"""A C1 piecewise-cubic curve y(x) given by knots, values and slopes.

    Outside ``[x[0], x[-1]]`` it continues as a straight line with the end slope (which is
    zero where the curve was clamped to zero there).

    **Lookup in O(1).** The segment of a query x is found without searching the knots: the
    range :math:`[x_0, x_{n-1}]` is cut into uniform cells of width w, chosen below the
    smallest knot spacing, so that each cell holds at most one knot; ``cells[c]`` is the
    index of the last knot at or below the left edge of cell c. A query's cell is
    :math:`c = \lfloor (x - x_0)/w \rfloor`, and one comparison with the next knot (plus a
    guard step each way against round-off in c) gives the segment i with
    :math:`x_i \le x < x_{i+1}`: the segment ``searchsorted`` finds, at a fixed cost of a few
    gathers whatever the number of knots (449 in the dense table, where the all-knot compare
    cost grew with the table). ``cells`` holds knot indices as floats, so that the pytree
    stays differentiable and stackable like every other leaf of the patient.
    """

    x: jax.Array
    y: jax.Array
    slope: jax.Array
    cells: jax.Array  # (n_cells,) index of the last knot <= each cell's left edge (float)
    cell_origin: jax.Array  # () x_0
    cell_scale: jax.Array  # () 1 / w, cells per unit of x

    def segment(self, xc: jax.Array) -> jax.Array:
        """Index i (int) of the segment [x_i, x_{i+1}] holding xc (clipped to the knots),
        the one ``searchsorted(x, xc, side="right") - 1`` gives, clipped to [0, n - 2]."""
        x = self.x
        n = x.shape[-1]
        c = jnp.clip(jnp.floor((xc - self.cell_origin) * self.cell_scale), 0,
                     self.cells.shape[-1] - 1).astype(jnp.int32)
        i = self.cells[c].astype(jnp.int32)
        i = i - (xc < x[i]).astype(jnp.int32)  # guard: round-off put xc one cell too far
        i = jnp.clip(i, 0, n - 2)
        for _ in range(2):  # the cell's own knot, and a guard step against round-off
            i = i + (xc >= x[jnp.minimum(i + 1, n - 1)]).astype(jnp.int32)
        return jnp.clip(i, 0, n - 2)

    def __call__(self, xq: jax.Array) -> jax.Array:
        x, y, m = self.x, self.y, self.slope
        xc = jnp.clip(xq, x[0], x[-1])
        i = self.segment(xc)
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


# The cell width is this fraction of the smallest knot spacing (below 1: a cell then holds at
# most one knot); at most MAX_CELLS cells (a table whose smallest spacing is below
# range / MAX_CELLS is refused).
CELL_FRACTION = 0.999
MAX_CELLS = 1_000_000


def lookup_cells(x: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(cells, origin, scale) of :class:`HermiteCurve`'s O(1) lookup for strictly increasing
    knots x: cell c covers [x_0 + c/scale, x_0 + (c+1)/scale) and ``cells[c]`` is the index of
    the last knot at or below its left edge."""
    x = np.asarray(x, dtype=float)
    width = CELL_FRACTION * float(np.min(np.diff(x)))
    n_cells = int(np.ceil((x[-1] - x[0]) / width)) + 1
    if n_cells > MAX_CELLS:
        raise InputError(f"curve knots {np.min(np.diff(x)):.3g} apart over a range of "
                         f"{x[-1] - x[0]:.3g} need {n_cells} lookup cells; at most "
                         f"{MAX_CELLS} are allowed")
    scale = 1.0 / width
    edges = x[0] + np.arange(n_cells) / scale
    cells = np.clip(np.searchsorted(x, edges, side="right") - 1, 0, len(x) - 2)
    return cells.astype(float), float(x[0]), scale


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
    cells, origin, scale = lookup_cells(x)
    return HermiteCurve(device_array(x), device_array(y), device_array(m),
                        device_array(cells, dtype=np.asarray(cells).dtype),
                        device_array(origin), device_array(scale))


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
