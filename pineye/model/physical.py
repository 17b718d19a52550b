"""Is this a physical eye? The one set of checks every patient passes: the loader's on a
patient file, the virtual cohorts' and the sensitivity study's on perturbed pytrees.

- globe semi-axes in the human range ``SEMI_AXIS_RANGE_M``; the geometric centre within
  ``GLOBE_CENTRE_OFFSET_MAX_M`` of the centre of rotation (the globe frame's origin);
- insertions on the sclera (of the globe about its geometric centre, ``globe_centre``) (a loaded patient's are projected onto it; a perturbation keeps
  them there);
- every origin and pulley inside the orbit (``ORBIT_EXTENT_M`` of the centre) and clear of the
  globe over the +-30 deg field of the Hess chart (10 deg grid): by ``ORBIT_CLEARANCE_M`` in
  primary gaze, not reached in eccentric gaze (an ellipsoid, or a globe turning about a point
  off its centre, sweeps the orbit as it turns);
- every muscle path's segments (origin -> pulley -> insertion) at least ``MIN_SEGMENT_M``
  long (a pulley at its origin or on its insertion leaves the line of pull undefined);
- maximal forces in ``F_MAX_RANGE_N``, tendon slack lengths in ``TENDON_SLACK_RANGE_M`` and
  optimal fibre lengths in ``FIBRE_LENGTH_RANGE_M`` (finite, positive, human); a non-negative
  passive scale;
- every muscle's primary-gaze fibre length inside its force-length curves.

Comparisons are written so that NaN fails them. SI units (m).
"""

from __future__ import annotations

import math

import numpy as np

from .globe import radial_distance_to_surface

INSERTION_TOLERANCE_M = 1.5e-3
# A pulley or origin closer than this to the sclera would be reached by the globe in gaze.
ORBIT_CLEARANCE_M = 0.5e-3
# Every orbit-fixed point lies within this distance of the globe centre (the orbit is
# about 45-50 mm deep; the annulus of Zinn, where the recti arise, is ~35 mm behind).
ORBIT_EXTENT_M = 80e-3
# Semi-axes outside this range are not a human globe (newborn ~8 mm, extreme myopia ~17 mm).
SEMI_AXIS_RANGE_M = (7e-3, 20e-3)
# The globe's geometric centre lies within this distance of its centre of rotation: MRI puts
# the rotation centre 2.2 +- 0.5 mm nasal and 0.8 +- 1.0 mm posterior of it (Clark & Demer,
# J AAPOS 2018); 5 mm is several SDs beyond, and a fifth of the globe's diameter.
GLOBE_CENTRE_OFFSET_MAX_M = 5e-3

# Gazes over which the orbit-fixed points must clear the globe: the +-30 deg field of the
# Hess chart, on a 10 deg grid (Fick angles; rotation matrices R, globe -> head). In primary
# gaze they must keep ORBIT_CLEARANCE_M; in eccentric gaze the globe must not reach them.
CLEARANCE_GAZES_DEG = [(h, v) for h in range(-30, 31, 10) for v in range(-30, 31, 10)]
CLEARANCE_NEEDED_M = np.array([ORBIT_CLEARANCE_M if g == (0, 0) else 0.0
                                for g in CLEARANCE_GAZES_DEG])


def _fick_matrix(h_deg: float, v_deg: float) -> np.ndarray:
    h, v = math.radians(h_deg), math.radians(v_deg)
    ry = np.array([[math.cos(-h), 0, math.sin(-h)], [0, 1, 0], [-math.sin(-h), 0, math.cos(-h)]])
    rz = np.array([[math.cos(v), -math.sin(v), 0], [math.sin(v), math.cos(v), 0], [0, 0, 1]])
    return ry @ rz


# point @ R gives R^T point: the head-frame point expressed in the rotated globe's frame.
CLEARANCE_ROTATIONS = np.stack([_fick_matrix(h, v) for h, v in CLEARANCE_GAZES_DEG], axis=0)

MUSCLE_NAMES = ("LR", "MR", "SR", "IR", "SO", "IO")

# Anatomical ranges of the muscle parameters (SI). Maximal isometric forces of human
# extraocular muscles are 0.5-1.6 N (UPAT v4: SO 0.60, IO 0.56, recti 1.18-1.57 N; Collins
# et al. 1981 measured rectus tensions of about 100 g-force): the range admits a muscle at a
# fiftieth of the weakest (a near-total palsy) up to ten times the strongest.
F_MAX_RANGE_N = (0.01, 16.0)
# Tendon lengths: recti 3.7-8.8 mm (Apt, Trans Am Ophthalmol Soc 1980), the SO's reflected
# tendon ~26 mm, the IO's ~1-2 mm (Sevel 1986): from a third of the shortest to twice the
# longest.
TENDON_SLACK_RANGE_M = (0.5e-3, 60e-3)
# Fibre lengths of the recti and obliques are ~35-50 mm (UPAT v4: 39.6-49.0 mm).
FIBRE_LENGTH_RANGE_M = (10e-3, 100e-3)
# The shortest segment of a muscle path (origin -> pulley, pulley -> insertion).
MIN_SEGMENT_M = 1e-3
INSERTION_ON_SCLERA_M = 1e-3 * INSERTION_TOLERANCE_M  # a pytree's insertions are on the sclera


def field_clearances(semi_axes, points, centre=None) -> np.ndarray:
    """Radial clearance (m) of head-frame ``points`` (..., 3) from the globe (semi-axes (3,),
    or (n, 3) for points (n, ..., 3); geometric centre ``centre`` in the globe frame, (3,) or
    (n, 3), default the origin) in each gaze of ``CLEARANCE_GAZES_DEG``: (..., k). The globe
    turns about the origin (the centre of rotation): a point p is at R^T p in the turned
    globe's frame, and its clearance is the radial distance from the sclera about c there.
    NaN (a point at the centre: 0 * (1 - 1/0)) counts as reached: -inf."""
    semi = np.asarray(semi_axes, dtype=float)
    pts = np.asarray(points, dtype=float)
    # p @ R_k = R_k^T p: the head-frame point in the rotated globe's frame, each gaze k
    in_globe = np.tensordot(pts, CLEARANCE_ROTATIONS, axes=([-1], [1]))  # (..., k, 3)
    if semi.ndim > 1:  # one globe per leading index
        semi = semi.reshape(semi.shape[:1] + (1,) * (in_globe.ndim - 2) + (3,))
    if centre is not None:
        centre = np.asarray(centre, dtype=float)
        if centre.ndim > 1:
            centre = centre.reshape(centre.shape[:1] + (1,) * (in_globe.ndim - 2) + (3,))
    # radial_distance_to_surface, written out per component: the same operations in the
    # same order (so the same numbers) without numpy's reductions over a last axis of 3,
    # which cost most of a 1,000-eye batch's checks
    q = [in_globe[..., i] - (0.0 if centre is None else centre[..., i]) for i in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        scaled = [(q[i] / semi[..., i]) ** 2 for i in range(3)]
        rho = np.sqrt(scaled[0] + scaled[1] + scaled[2])
        c = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) * (1.0 - 1.0 / rho)
    return np.where(np.isfinite(c), c, -np.inf)


def physical_problems(patients) -> list:
    """For a stacked batch of Patient pytrees (leading axis n), or one patient: per patient the
    first problem found (a sentence) or None. Vectorised over the batch."""
    semi = np.atleast_2d(np.asarray(patients.semi_axes, dtype=float))  # (n, 3)
    n = semi.shape[0]
    centre = np.asarray(patients.globe_centre, dtype=float).reshape(n, 3)

    def rows(x, trailing):
        return np.asarray(x, dtype=float).reshape((n,) + trailing)

    ins, org, pul = (rows(x, (6, 3)) for x in (patients.insertion, patients.origin,
                                                patients.pulley))
    problems: list = [None] * n

    def flag(bad, message):
        for i in np.flatnonzero(bad):
            if problems[i] is None:
                problems[i] = message(int(i))

    lo, hi = SEMI_AXIS_RANGE_M
    flag(~np.all((semi >= lo) & (semi <= hi), axis=1),
         lambda i: f"globe semi-axes {np.round(semi[i] * 1e3, 3)} mm outside "
                   f"{lo * 1e3:g}-{hi * 1e3:g} mm")
    offset = np.linalg.norm(centre, axis=1)
    flag(~(offset <= GLOBE_CENTRE_OFFSET_MAX_M),
         lambda i: f"the globe's geometric centre is {offset[i] * 1e3:.3g} mm from its centre "
                   f"of rotation (at most {GLOBE_CENTRE_OFFSET_MAX_M * 1e3:g} mm)")
    with np.errstate(divide="ignore", invalid="ignore"):
        d_ins = np.asarray(radial_distance_to_surface(semi[:, None, :], ins,
                                                      centre[:, None, :]))  # (n, 6)
    off = ~(np.abs(d_ins) <= INSERTION_ON_SCLERA_M)
    flag(np.any(off, axis=1),
         lambda i: f"{MUSCLE_NAMES[int(np.argmax(off[i]))]} insertion is off the sclera")
    for label, pts in (("origin", org), ("pulley", pul)):
        far = ~(np.linalg.norm(pts, axis=-1) <= ORBIT_EXTENT_M)
        flag(np.any(far, axis=1), lambda i, far=far, label=label:
             f"the {MUSCLE_NAMES[int(np.argmax(far[i]))]} {label} lies beyond the orbit")
        reached = ~np.all(field_clearances(semi, pts, centre) - CLEARANCE_NEEDED_M >= 0,
                          axis=2)
        flag(np.any(reached, axis=1), lambda i, reached=reached, label=label:
             f"the globe reaches the {MUSCLE_NAMES[int(np.argmax(reached[i]))]} {label} in "
             "the +-30 deg field of gaze")
    for what, a_pts, b_pts in (("origin -> pulley", org, pul), ("pulley -> insertion", pul, ins)):
        short = ~(np.linalg.norm(b_pts - a_pts, axis=-1) >= MIN_SEGMENT_M)
        flag(np.any(short, axis=1), lambda i, short=short, what=what:
             f"the {MUSCLE_NAMES[int(np.argmax(short[i]))]} path segment {what} is shorter "
             f"than {MIN_SEGMENT_M * 1e3:g} mm (its line of pull is undefined)")
    for what, arr, (lo_, hi_), unit, scale in (
            ("maximal force", patients.f_max, F_MAX_RANGE_N, "N", 1.0),
            ("tendon slack length", patients.tendon_slack_length, TENDON_SLACK_RANGE_M, "mm",
             1e3),
            ("optimal fibre length", patients.optimal_fibre_length, FIBRE_LENGTH_RANGE_M, "mm",
             1e3)):
        a = rows(arr, (6,))
        bad = ~((a >= lo_) & (a <= hi_))
        flag(np.any(bad, axis=1), lambda i, what=what, a=a, bad=bad, lo_=lo_, hi_=hi_,
             unit=unit, scale=scale:
             f"the {MUSCLE_NAMES[int(np.argmax(bad[i]))]} {what} "
             f"{a[i][int(np.argmax(bad[i]))] * scale:.4g} {unit} is outside the human range "
             f"{lo_ * scale:g}-{hi_ * scale:g} {unit}")
    flag(~(rows(patients.passive_scale, ()) >= 0), lambda i: "the passive force scale is negative")
    path = np.linalg.norm(pul - org, axis=2) + np.linalg.norm(ins - pul, axis=2)
    l_norm = ((path - rows(patients.tendon_slack_length, (6,)))
              / rows(patients.optimal_fibre_length, (6,)))
    knots = np.asarray(patients.curves.active.x, dtype=float)
    knots = knots.reshape(n, -1) if knots.ndim > 1 else np.tile(knots, (n, 1))
    a_lo, a_hi = knots[:, :1], knots[:, -1:]
    out = ~((l_norm > a_lo) & (l_norm < a_hi))
    flag(np.any(out, axis=1), lambda i: (
        f"{MUSCLE_NAMES[int(np.argmax(out[i]))]} fibre length "
        f"{l_norm[i][int(np.argmax(out[i]))]:.3f} l_opt is outside the force-length curves "
        f"({a_lo[i, 0]:g}-{a_hi[i, 0]:g})"))
    return problems
