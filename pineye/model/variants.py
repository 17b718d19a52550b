r"""Patient variants: the reference (emmetropic) eye, and patient-specific globes.

**The reference eye.** The reference right eye is the UPAT v4 geometry and mechanics
(``data/upat_v4_muscles.csv``, ``data/upat_v4_globe.json``). :func:`reference_spec` keeps its
insertions as the source gives them (0-1 mm off the 12 mm sphere); the loader projects them
radially onto the sclera (see :mod:`pineye.patient`).

**Patient-specific globes.** :func:`generate_patient` makes a patient from a
refraction, from measured semi-axes or from an axial length:

* The globe becomes an ellipsoid, a non-uniform scaling of the 12 mm sphere. From a
  refraction R (D, negative for myopia) the growth rates of Atchison et al. 2004
  (``data/atchison2004_growth.json``) give the semi-axes, see :func:`myopic_semi_axes`.
* Origins and pulleys stay where they are (they hang in the orbit); so do the muscles'
  mechanics and the orbital tissue. The globe mass keeps its reference value: it does not
  enter the statics, and the patient-file parser does not read it back (so a different value
  would not survive a round trip through the file).
* Insertions move with the sclera, by one of two rules (``insertions=``):

  ``"arc"`` (default)
      each insertion keeps its arc distance from the limbus, measured along the sclera on
      the meridian through it (the section of the globe by the plane that holds the axial
      axis and the insertion). The limbus is the corneal margin: the circle of scleral points
      at ``LIMBUS_RADIUS_M`` = 5.85 mm from the axial axis (half the 11.7 mm horizontal
      corneal diameter), on the anterior side; the cornea does not grow with myopia, so the
      same circle is used on every globe. The new insertion is on the same meridian.
  ``"scaled"``
      each insertion (first projected radially onto the reference sphere, as the loader
      does) is multiplied component-wise by new / old semi-axes, i.e. carried by the same
      non-uniform scaling as the globe.

  The default is ``"arc"`` because that is what is measured: limbus-to-insertion distances
  do not change with axial length (SD-OCT in 187 adults: MR 5.22 +/- 0.51 mm, LR
  6.47 +/- 0.52 mm, uncorrelated with axial length), and
  surgeons place and measure insertions from the limbus. Scaling instead moves every
  insertion away from the limbus with the elongation (at -9 D by 0.5-1.0 mm for the recti,
  2.5-2.6 mm for the obliques; :func:`limbus_arc_distance`), which myopic eyes do not show.

Both rules are the identity when the globe does not change: an unchanged globe gives back,
to the bit, the radially projected reference insertions that the loader would compute
(:func:`carry_insertions` returns them as such; the arc rule's Newton solve alone would
reproduce them to ~1e-19 m).
The shipped ``urdf/emmetropic.urdf`` is therefore ``to_urdf(generate_patient(0.0))``, with
the insertions already on the sclera (the loader's projection moves them by < 1e-11 m, the
file's 10 digits); it loads into the same model as ``to_urdf(reference_spec())`` does, to
those digits.

The globe grows about its centre, which stays orbit-fixed: at -9 D the corneal apex, hence the
limbus, moves 1.6 mm forward, and with the arc rule the rectus insertions follow it (1.5-1.7 mm
anteriorly); with the scaled rule they move ~1 mm, partly away from the limbus.

**The centre of rotation** (``rotation_centre``). ``"geometric"`` (default): the globe turns
about its geometric centre, the frame's origin. ``"measured"``: it turns about the point MRI
finds, 2.2 mm nasal and 0.8 mm posterior of the geometric centre in normal eyes (Clark &
Demer 2018), the posterior offset changing by -0.15 mm per mm of axial length (derived; see
:func:`measured_globe_centre` and ``data/myopic_anatomy.json``). The globe and the orbit keep
their places; the frame's origin moves to the pivot, so every point is translated by the
geometric centre's offset c and the patient file states c (``Patient.globe_centre``). The
sclera, the limbus and every arc along them are then about c. This choice is not the
identity on the emmetropic globe: the emmetropic reference of a comparison must use it too.

Regenerate the four shipped files with::

    python -c "from pineye.variants import regenerate_shipped_variants as r; r('urdf')"
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import globe
from ..datafiles import bundled_rows, bundled_text
from .patient import INSERTION_TOLERANCE_M, SEMI_AXIS_RANGE_M, MuscleSpec, PatientSpec, load_patient_text, mirrored, to_urdf
from ..units import MM
from ..errors import InputError, PatientFileError, SolverError

UPAT_SOURCE = ("UPAT oculomotor model v4 (Filip, Stanev, Moustakas 2018, arXiv:1807.07332; "
               "mitkof6/upat_eye_model, CC BY 4.0)")
GROWTH_DATA_FILE = "atchison2004_growth.json"

# Refractions accepted by myopic_semi_axes (D). Atchison 2004 measured myopes to about
# -12 D and emmetropes (no hyperopes): the linear growth law is extrapolated 3 D further
# into high myopia (to -15 D: axial length 29.25 mm, a common value in the high myopes who
# come to strabismus surgery) and into moderate hyperopia (to +6 D: 21.9 mm, consistent
# with the usual ~3 D per mm of axial length). Beyond that the linear law is a guess; pass
# measured semi-axes instead. The shape law accepts the whole range, but the patient built
# from it must also fit its orbit: with the emmetropic origins and pulleys, a globe beyond
# about -14.5 D reaches the IR pulley in 30 deg oblique gaze and is refused by the loader
# (patient._check_geometry), as an eye whose orbit would need its own imaging.
REFRACTION_RANGE_D = (-15.0, 6.0)
# The limbus (corneal margin) as a circle about the axial axis: half the 11.7 mm horizontal
# corneal diameter.
LIMBUS_RADIUS_M = 5.85e-3
INSERTION_RULES = ("arc", "scaled")
DEFAULT_INSERTION_RULE = "arc"
# Modelling choices of the myopic eye (issue 14; see the module docstring, "Choices").
GROWTH_RULES = ("centre", "posterior")
DEFAULT_GROWTH = "centre"
MUSCLE_RULES = ("reference", "adapted")
DEFAULT_MUSCLES = "adapted"
PULLEY_RULES = ("orbit", "myopic")
DEFAULT_PULLEY_POSITION = "orbit"
ROTATION_CENTRES = ("geometric", "measured")
DEFAULT_ROTATION_CENTRE = "geometric"
MYOPIC_ANATOMY_FILE = "myopic_anatomy.json"
# A measured limbus-to-insertion arc is accepted within this range (mm): the recti's
# published means are 5.2-7.7 mm with SDs ~0.5 mm; an oblique's insertion is not measured
# from the limbus.
INSERTION_ARC_RANGE_MM = (3.0, 12.0)
PULLEY_OFFSET_MAX_MM = 8.0
# The shipped patient files (urdf/), by refraction (D), made with the default rule.
SHIPPED_VARIANTS = {
    "emmetropic.urdf": 0.0,
    "myopic_-3D.urdf": -3.0,
    "myopic_-6D.urdf": -6.0,
    "myopic_-9D.urdf": -9.0,
}

# The arc rule's solve (globe.angle_for_arc) is checked against this residual (m).
ARC_TOLERANCE_M = 1e-12
_NAME_RE = re.compile(r"^[A-Za-z0-9_.+\-]+$")


# ----------------------------------------------------------------------------- reference eye


def reference_muscles() -> tuple[MuscleSpec, ...]:
    """The six muscles of the reference right eye, in SI units."""
    muscles = []
    for r in bundled_rows("upat_v4_muscles.csv"):
        def point(prefix):
            return np.array([float(r[f"{prefix}_{c}"]) for c in "xyz"]) * MM
        muscles.append(MuscleSpec(
            name=r["muscle"],
            origin=point("origin"),
            pulley=point("pulley"),
            insertion=point("insertion"),
            f_max_n=float(r["f_max_n"]),
            optimal_fibre_length_m=float(r["optimal_fibre_length_mm"]) * MM,
            tendon_slack_length_m=float(r["tendon_slack_length_mm"]) * MM,
            pulley_follows=r["pulley_follows"],
            pulley_gain=float(r["pulley_gain"]),
            source=UPAT_SOURCE,
        ))
    return tuple(muscles)


def reference_globe() -> dict:
    return json.loads(bundled_text("upat_v4_globe.json"))


def reference_spec(side: str = "right", name: str = "emmetropic") -> PatientSpec:
    """The healthy emmetropic reference eye (12 mm sphere, UPAT v4 muscles)."""
    g = reference_globe()
    r = g["globe_radius_mm"] * MM
    spec = PatientSpec(
        name=name,
        side="right",
        semi_axes_m=(r, r, r),
        muscles=reference_muscles(),
        orbital_k_linear=g["orbital_k_linear_nm_per_rad"],
        orbital_k_cubic=g["orbital_k_cubic_nm_per_rad3"],
        passive_scale=g["passive_force_scale"],
        globe_mass_kg=g["globe_mass_kg"],
        description="Healthy emmetropic right eye: 12 mm spherical globe, UPAT v4 muscles",
        sources={"geometry": UPAT_SOURCE, "orbit": g["_source"]},
    )
    return mirrored(spec) if side == "left" else spec


# ----------------------------------------------------------------------------- globe shape


def atchison_growth() -> dict:
    """Atchison 2004 growth rates (mm of full dimension per dioptre of myopia), with source."""
    return json.loads(bundled_text(GROWTH_DATA_FILE))


def _check_finite(value, what: str) -> float:
    from ..checks import number

    return number(value, what)


_AXIS_NAMES = ("axial semi-axis", "vertical semi-axis", "horizontal semi-axis")


def check_semi_axes(semi_axes_m, what: str = "globe semi-axes") -> tuple[float, float, float]:
    """Validate three semi-axes in metres (axial, vertical, horizontal); return them as floats.

    Raises ValueError naming the problem: not three numbers, not finite, not positive, or
    outside the human range ``SEMI_AXIS_RANGE_M`` (a hint about units or diameters).
    """
    from ..checks import vector

    values = [float(v) for v in vector(semi_axes_m, what, 3, names=_AXIS_NAMES)]
    lo, hi = SEMI_AXIS_RANGE_M
    for axis, v in zip(("axial", "vertical", "horizontal"), values):
        if not math.isfinite(v):
            raise InputError(f"{what}: the {axis} semi-axis must be finite, got {v}")
        if v <= 0:
            raise InputError(f"{what}: the {axis} semi-axis must be positive, got {v} m")
        if not lo <= v <= hi:
            raise InputError(
                f"{what}: the {axis} semi-axis {v * 1e3:.4g} mm is outside the human range "
                f"{lo * 1e3:.0f}-{hi * 1e3:.0f} mm (semi-axes, not diameters; semi_axes_m "
                "takes metres, semi_axes_mm millimetres)")
    return tuple(values)


def _semi_axes_from_growth(growth_d: float, base_radius_m: float) -> tuple[float, float, float]:
    """Semi-axes of the base sphere grown by ``growth_d`` dioptres of myopia (may be < 0)."""
    rates = atchison_growth()
    # The rates are for full dimensions (diameters): each semi-axis grows by half.
    return tuple(base_radius_m + 0.5 * rates[key]["value"] * MM * growth_d
                 for key in ("length_mm_per_d", "height_mm_per_d", "width_mm_per_d"))


def _check_base_radius(base_radius_m) -> float:
    base = _check_finite(base_radius_m, "base_radius_m")
    check_semi_axes((base, base, base), "base globe radius")
    return base


def myopic_semi_axes(refraction_d: float, base_radius_m: float = 0.012
                     ) -> tuple[float, float, float]:
    """Globe semi-axes (m; axial, vertical, horizontal) of an eye of refraction R (D).

    Atchison et al. 2004 (MRI): per dioptre of myopia the globe's length grows by 0.35 mm,
    its height by 0.19 mm and its width by 0.10 mm (``data/atchison2004_growth.json``, with
    the 95 % CIs). These are growths of full dimensions (diameters), so each *semi*-axis
    grows by half the rate: axial = r - 0.175 mm/D * R, vertical = r - 0.095 mm/D * R,
    horizontal = r - 0.050 mm/D * R, with r = ``base_radius_m`` the emmetropic sphere.
    R is negative for myopia (-9 D gives a longer globe), positive for hyperopia (shorter).

    Accepted: ``REFRACTION_RANGE_D`` = -15 D to +6 D. Atchison's eyes reach about -12 D and
    include no hyperopes; the linear law is extrapolated 3 D into high myopia (to a 29.25 mm
    axial length, typical of the highly myopic eyes operated for strabismus) and into
    moderate hyperopia (21.9 mm, matching the usual ~3 D per mm of axial length). Outside it,
    or for a NaN, a ValueError names the problem; give measured semi-axes instead.
    """
    refraction = _check_finite(refraction_d, "refraction_d")
    lo, hi = REFRACTION_RANGE_D
    if not lo <= refraction <= hi:
        raise InputError(
            f"refraction {refraction:+.2f} D is outside the supported range {lo:+.0f} to "
            f"{hi:+.0f} D: the Atchison 2004 growth law is measured to about -12 D and only "
            "extrapolated this far; give measured semi-axes (semi_axes_mm) instead")
    return check_semi_axes(_semi_axes_from_growth(-refraction, _check_base_radius(base_radius_m)),
                           f"globe of refraction {refraction:+g} D on a "
                           f"{float(base_radius_m) * 1e3:g} mm base")


def semi_axes_from_axial_length(axial_length_mm: float, base_radius_m: float = 0.012
                                ) -> tuple[float, float, float]:
    """Globe semi-axes (m) of an eye whose outer axial length is ``axial_length_mm`` (mm).

    The axial semi-axis is half the length. The vertical and horizontal semi-axes are not
    measured by biometry; they grow with the axial one in Atchison's ratios (height
    0.19/0.35, width 0.10/0.35 of the length's growth), so that an axial length gives the
    same globe as the refraction that produces it (24 mm = emmetropic 12 mm sphere, 27.15 mm
    = -9 D). If the other radii are measured, pass all three as semi-axes instead.

    The length is that of the scleral ellipsoid (corneal apex to the posterior scleral
    surface, 24 mm for the reference sphere). Optical biometry (corneal apex to the retina)
    reads roughly 0.5-1 mm less; pineye does not add that offset, convert first. Accepted:
    the lengths of the refraction range, 21.9-29.25 mm (see :func:`myopic_semi_axes`).
    """
    length = _check_finite(axial_length_mm, "axial_length_mm")
    if length <= 0:
        raise InputError(f"axial_length_mm must be positive, got {length} mm")
    base = _check_base_radius(base_radius_m)
    rate = atchison_growth()["length_mm_per_d"]["value"]
    lo_d, hi_d = REFRACTION_RANGE_D
    lo, hi = 2 * base / MM - rate * hi_d, 2 * base / MM - rate * lo_d
    if not lo - 1e-9 <= length <= hi + 1e-9:
        raise InputError(
            f"axial length {length:.3g} mm is outside the supported range {lo:.2f}-{hi:.2f} mm "
            "(the refraction range of the Atchison 2004 growth law; check the units: mm); "
            "give all three measured semi-axes (semi_axes_mm) instead")
    return check_semi_axes(_semi_axes_from_growth((length - 2 * base / MM) / rate, base),
                           f"globe of axial length {length:g} mm")


# ----------------------------------------------------------------------------- insertions


def _meridian(p):
    """Unit vectors of the meridian plane of p: e (axial, anterior) and w (toward p, ⟂ e)."""
    e = jnp.array([1.0, 0.0, 0.0])
    w = p.at[0].set(0.0)
    return e, w / jnp.linalg.norm(w)


def _limbus_angle(semi_axes, w, limbus_radius):
    """Polar angle (from the anterior pole) of the limbus on the meridian of direction w.

    The meridian is an ellipse with semi-axes a (axial) and q (along w); its anterior point
    at distance R_L from the axis is (a sqrt(1 - (R_L/q)^2), R_L).
    """
    q = 1.0 / jnp.sqrt(jnp.sum((w / semi_axes) ** 2))
    x = semi_axes[0] * jnp.sqrt(1.0 - (limbus_radius / q) ** 2)
    return jnp.arctan2(limbus_radius, x)


def _arc_from_limbus(semi_axes, e, w, phi_limbus, phi):
    """Arc length (m) along the meridian from the limbus to polar angle phi (globe.arc_length)."""
    u = jnp.cos(phi_limbus) * e + jnp.sin(phi_limbus) * w
    v = -jnp.sin(phi_limbus) * e + jnp.cos(phi_limbus) * w
    return globe.arc_length(semi_axes, u, v, phi - phi_limbus)


def _polar_angle(e, w, p):
    return jnp.arctan2(jnp.dot(p, w), jnp.dot(p, e))


@jax.jit
def _limbus_arc(semi_axes, points, limbus_radius):
    def one(p):
        e, w = _meridian(p)
        return _arc_from_limbus(semi_axes, e, w, _limbus_angle(semi_axes, w, limbus_radius),
                                _polar_angle(e, w, p))
    return jax.vmap(one)(points)


def _arc_solve(semi, p, target, limbus_radius):
    """One point: the rotation delta (rad) in its meridian plane that puts it at the limbus
    arc ``target`` (m) on the globe ``semi``, the residual (m), and the meridian's unit
    tangent at the point (toward posterior). The meridian from the limbus is a plane section
    of the sclera: the angle whose arc is ``target`` is :func:`globe.angle_for_arc`'s (the
    one Newton solve on arc length, from the spherical guess target / |p|)."""
    e, w = _meridian(p)
    phi0 = _polar_angle(e, w, p)
    phi_limbus = _limbus_angle(semi, w, limbus_radius)
    u = jnp.cos(phi_limbus) * e + jnp.sin(phi_limbus) * w
    v = -jnp.sin(phi_limbus) * e + jnp.cos(phi_limbus) * w
    delta = phi_limbus + globe.angle_for_arc(semi, u, v, target, jnp.linalg.norm(p)) - phi0
    residual = _arc_from_limbus(semi, e, w, phi_limbus, phi0 + delta) - target
    tangent = -jnp.sin(phi0) * e + jnp.cos(phi0) * w
    return delta, residual, tangent


@jax.jit
def _arc_carry(old_semi, new_semi, points, limbus_radius):
    """Per point: the meridian rotation delta (rad) that keeps the limbus arc it had on
    ``old_semi`` on ``new_semi``, the residual (m) and the meridian's unit tangent."""

    def one(p):
        e, w = _meridian(p)
        target = _arc_from_limbus(old_semi, e, w, _limbus_angle(old_semi, w, limbus_radius),
                                  _polar_angle(e, w, p))
        return _arc_solve(new_semi, p, target, limbus_radius)

    return jax.vmap(one)(points)


def _centre_or_none(centre):
    """A globe centre (m) validated as three finite numbers, or None for the origin."""
    if centre is None:
        return None
    from ..checks import vector

    c = np.asarray(vector(centre, "centre (m)", 3), dtype=float)
    return None if not np.any(c) else c


def limbus_arc_distance(semi_axes, points, limbus_radius_m: float = LIMBUS_RADIUS_M,
                        centre=None) -> np.ndarray:
    """Arc distance (m) from the limbus to each surface point, along the sclera on its meridian.

    ``points`` is (3,) or (n, 3), on the ellipsoid of ``semi_axes`` (m) about ``centre``
    (the globe's geometric centre in the globe frame, default the origin; the patient's
    ``globe_centre``). The limbus is the circle of scleral points at ``limbus_radius_m`` from
    the globe's axial axis (through the geometric centre), anterior side.
    """
    from ..checks import number, points as check_points

    semi = check_semi_axes(semi_axes, "semi_axes")
    pts = check_points(points, "points (m)", lo=-1.0, hi=1.0)
    c = _centre_or_none(centre)
    if c is not None:
        pts = np.atleast_2d(pts) - c
    flat = np.atleast_2d(pts)
    if np.any(np.hypot(flat[:, 1], flat[:, 2]) < 1e-9):  # its meridian plane is undefined
        raise InputError("a point on the globe's axial axis (its centre or a pole) has no "
                         "meridian to measure a limbus arc on")
    limbus = number(limbus_radius_m, "limbus_radius_m", 0.0, min(semi[1:]), lo_open=True,
                    hi_open=True, unit="m")
    out = np.asarray(_limbus_arc(jnp.asarray(semi), jnp.asarray(pts), limbus))
    return out if np.ndim(points) == 2 else out[0]


def carry_insertions(insertions, old_semi_axes, new_semi_axes, rule: str = DEFAULT_INSERTION_RULE,
                     limbus_radius_m: float = LIMBUS_RADIUS_M, centre=None) -> np.ndarray:
    """Insertions (n, 3, m) carried from a globe onto a rescaled one, by ``rule``.

    Both globes are about ``centre`` (their geometric centre in the globe frame, default the
    origin): the rules act on the insertions relative to it.

    Each insertion is first projected radially onto the old globe (as the loader does). Then
    ``"scaled"`` multiplies it component-wise by new/old semi-axes; ``"arc"`` keeps its
    limbus arc distance on its meridian (see the module docstring). The result lies on the
    new globe; when the globe does not change, it is the radial projection, to the bit
    (returned as such: both rules are the identity there).
    """
    from ..checks import choice

    choice(rule, "rule (insertion carrying rule)", tuple(INSERTION_RULES))
    c = _centre_or_none(centre)
    if c is not None:
        return carry_insertions(np.atleast_2d(np.asarray(insertions, float)) - c, old_semi_axes,
                                new_semi_axes, rule, limbus_radius_m) + c
    from ..checks import number, points as check_points

    old = np.asarray(check_semi_axes(old_semi_axes, "old_semi_axes"))
    new = np.asarray(check_semi_axes(new_semi_axes, "new_semi_axes"))
    raw = check_points(insertions, "insertions (m)", lo=-1.0, hi=1.0)
    limbus_radius_m = number(limbus_radius_m, "limbus_radius_m", 0.0,
                             float(min(old[1:].min(), new[1:].min())), lo_open=True,
                             hi_open=True, unit="m")
    if not np.all(np.abs(np.asarray(globe.radial_distance_to_surface(old, raw)))
                  <= INSERTION_TOLERANCE_M):
        raise InputError(f"insertions must lie within {INSERTION_TOLERANCE_M * 1e3:g} mm of "
                         "the old globe's sclera")
    on_axis = np.hypot(raw[:, 1], raw[:, 2]) < 1e-9
    if np.any(on_axis):
        raise InputError("an insertion on the globe's axial axis has no meridian to be carried on")
    projected = np.asarray(globe.project_radially(old, raw))
    if np.array_equal(old, new):
        # Both rules are the identity on an unchanged globe; say so exactly (the arc rule's
        # Newton solve would return it to ~1e-19 m only).
        return projected
    if rule == "scaled":
        return projected * (new / old)
    delta, residual, tangent = (np.asarray(a) for a in _arc_carry(
        jnp.asarray(old), jnp.asarray(new), jnp.asarray(projected), float(limbus_radius_m)))
    if not np.all(np.abs(residual) < ARC_TOLERANCE_M):
        raise SolverError(f"arc rule did not converge: limbus arc residuals {residual} m")
    # Rotate each direction by delta in its meridian plane, then onto the new sclera.
    length = np.linalg.norm(raw, axis=1, keepdims=True)
    moved = np.cos(delta)[:, None] * raw + np.sin(delta)[:, None] * length * tangent
    return np.asarray(globe.project_radially(new, moved))


@jax.jit
def _arc_place(semi, points, targets, limbus_radius):
    """Per point: the meridian rotation delta (rad) that puts it at the limbus arc
    ``targets`` (m) on its meridian, the residual (m), and the meridian's unit tangent."""
    return jax.vmap(lambda p, target: _arc_solve(semi, p, target, limbus_radius))(points, targets)


def place_insertions(insertions, semi_axes, arcs_m, limbus_radius_m: float = LIMBUS_RADIUS_M,
                     centre=None) -> np.ndarray:
    """Insertions (n, 3, m, on the globe of ``semi_axes`` about ``centre``, default the origin)
    moved along their own meridians to the limbus arc distances ``arcs_m`` (n,, m): measured
    limbus-to-insertion distances."""
    c = _centre_or_none(centre)
    if c is not None:
        return place_insertions(np.atleast_2d(np.asarray(insertions, float)) - c, semi_axes,
                                arcs_m, limbus_radius_m) + c
    semi = np.asarray(semi_axes, dtype=float)
    pts = np.asarray(globe.project_radially(semi, np.atleast_2d(np.asarray(insertions, float))))
    delta, residual, tangent = (np.asarray(a) for a in _arc_place(
        jnp.asarray(semi), jnp.asarray(pts), jnp.asarray(np.asarray(arcs_m, float)),
        float(limbus_radius_m)))
    if not np.all(np.abs(residual) < ARC_TOLERANCE_M):
        raise SolverError(f"placing measured insertions did not converge: residuals {residual} m")
    length = np.linalg.norm(pts, axis=1, keepdims=True)
    moved = np.cos(delta)[:, None] * pts + np.sin(delta)[:, None] * length * tangent
    return np.asarray(globe.project_radially(semi, moved))


def measured_globe_centre(axial_length_change_mm: float = 0.0,
                          anatomy: dict | None = None) -> np.ndarray:
    r"""The globe's geometric centre (m, right-eye globe frame: x anterior, y up, z lateral)
    seen from a measured centre of rotation, for an eye ``axial_length_change_mm`` (mm)
    longer than the 24 mm emmetropic reference (``data/myopic_anatomy.json``,
    ``rotation_centre``).

    Clark & Demer (MRI, normal eyes) put the rotation centre :math:`n_0` = 2.2 mm nasal and
    :math:`p_0` = 0.8 mm posterior to the geometric centre, so the geometric centre is
    :math:`c = (p(\Delta L), 0, n(\Delta L))` from it with
    :math:`p = p_0 + s_p \Delta L`, :math:`n = n_0 + s_n \Delta L`: :math:`s_p` = -0.15 mm/mm
    (derived from the centre of rotation's correlation with axial length, 0.35 mm per mm
    behind the corneal apex, against the geometric centre's 0.5), :math:`s_n` = 0 (not
    measured). A left eye mirrors z (:func:`pineye.model.patient.mirrored`)."""
    d = (anatomy or myopic_anatomy())["rotation_centre"]
    change = _check_finite(axial_length_change_mm, "axial_length_change_mm")
    posterior = (d["posterior_offset_mm"]["value"]
                 + d["posterior_offset_mm_per_mm_axial_length"]["value"] * change)
    nasal = d["nasal_offset_mm"]["value"] + d["nasal_offset_mm_per_mm_axial_length"]["value"] * change
    return np.array([posterior, 0.0, nasal]) * MM


def myopic_anatomy() -> dict:
    """The published values behind the myopic-eye choices, with sources
    (``data/myopic_anatomy.json``)."""
    return json.loads(bundled_text(MYOPIC_ANATOMY_FILE))


def _check_choice(value, allowed, what):
    from ..checks import choice

    return choice(value, what, tuple(allowed))  # a str among them (an array is refused)


def _check_insertion_arcs(insertion_mm) -> dict[str, float]:
    """{muscle: limbus-to-insertion arc (mm)} validated: recti only, finite, in range."""
    if insertion_mm is None:
        return {}
    if not isinstance(insertion_mm, dict):
        raise InputError("insertion_mm must map rectus names to mm from the limbus, e.g. "
                         f"{{'LR': 6.9, 'MR': 5.5}}, got {insertion_mm!r}")
    lo, hi = INSERTION_ARC_RANGE_MM
    out = {}
    for name, value in insertion_mm.items():
        if not isinstance(name, str):
            raise InputError(f"insertion_mm: muscle names are strings (LR, MR, SR, IR), got "
                             f"{name!r}")
        key = name.strip().upper()
        if key not in ("LR", "MR", "SR", "IR"):
            raise InputError(f"insertion_mm: {name!r} is not a rectus muscle (LR, MR, SR, IR); "
                             "oblique insertions are not measured from the limbus")
        if key in out:
            raise InputError(f"insertion_mm: {key} given twice")
        v = _check_finite(value, f"insertion_mm[{key}]")
        if not lo <= v <= hi:
            raise InputError(f"insertion_mm[{key}] = {v:g} mm is outside {lo:g}-{hi:g} mm "
                             "(the limbus-to-insertion arc in mm; rectus means are 5-8 mm)")
        out[key] = v
    return out


def _check_pulley_offsets(pulley_offsets_mm) -> dict[str, np.ndarray]:
    """{muscle: (dx, dy, dz) mm} validated (x anterior, y up, z lateral of a right eye)."""
    if pulley_offsets_mm is None:
        return {}
    if not isinstance(pulley_offsets_mm, dict):
        raise InputError("pulley_offsets_mm must map muscle names to (dx, dy, dz) in mm, got "
                         f"{pulley_offsets_mm!r}")
    names = [m.name for m in reference_muscles()]
    out = {}
    for name, value in pulley_offsets_mm.items():
        if not isinstance(name, str):
            raise InputError(f"pulley_offsets_mm: muscle names are strings, got {name!r}")
        key = name.strip().upper()
        if key not in names:
            raise InputError(f"pulley_offsets_mm: unknown muscle {name!r}; muscles are "
                             f"{', '.join(names)}")
        if key in out:
            raise InputError(f"pulley_offsets_mm: {key} given twice")
        from ..checks import vector

        # vector() refuses a string ("123" is not (1, 2, 3)), a dict, a ragged or NaN value
        v = vector(value, f"pulley_offsets_mm[{key}] (dx, dy, dz mm)", 3, unit="mm")
        if np.linalg.norm(v) > PULLEY_OFFSET_MAX_MM:
            raise InputError(f"pulley_offsets_mm[{key}] moves the pulley "
                             f"{np.linalg.norm(v):.1f} mm: more than {PULLEY_OFFSET_MAX_MM:g} mm "
                             "is not a pulley displacement MRI reports (check the units: mm)")
        out[key] = v
    return out


def _primary_paths(muscles) -> np.ndarray:
    """Primary-gaze path lengths (m): origin -> pulley -> insertion."""
    return np.array([np.linalg.norm(m.pulley - m.origin) + np.linalg.norm(m.insertion - m.pulley)
                     for m in muscles])


# ----------------------------------------------------------------------------- patients


def _default_name(refraction, semi_axes_given, axial_length) -> str:
    if semi_axes_given:
        return "measured"
    if axial_length is not None:
        return f"axial_{axial_length:g}mm"
    if refraction == 0:
        return "emmetropic"
    return f"{'myopic' if refraction < 0 else 'hyperopic'}_{refraction:+g}D"


def generate_patient(refraction_d: float = 0.0, *, semi_axes_m=None, semi_axes_mm=None,
                     axial_length_mm: float | None = None,
                     insertions: str = DEFAULT_INSERTION_RULE, side: str = "right",
                     name: str | None = None, growth: str = DEFAULT_GROWTH,
                     muscles: str = DEFAULT_MUSCLES,
                     pulley_position: str = DEFAULT_PULLEY_POSITION,
                     rotation_centre: str = DEFAULT_ROTATION_CENTRE,
                     insertion_mm: dict | None = None,
                     pulley_offsets_mm: dict | None = None) -> PatientSpec:
    """A patient-specific eye: the reference eye on a globe of the given shape.

    Give the shape as ONE of: ``refraction_d`` (D, negative for myopia; Atchison 2004
    growth, :func:`myopic_semi_axes`), ``semi_axes_m`` / ``semi_axes_mm`` (measured,
    (axial, vertical, horizontal), metres or millimetres) or ``axial_length_mm`` (mm, see
    :func:`semi_axes_from_axial_length`). ``insertions`` is the carrying rule, ``"arc"``
    (default: the limbus-to-insertion distance is kept, as measured in myopic eyes) or
    ``"scaled"`` (see the module docstring). Origins, pulleys, muscle mechanics and orbital
    tissue are the reference ones. ``side="left"`` mirrors the eye.

    The result is validated as a patient file (:func:`pineye.patient.load_patient_text`):
    a globe that reaches a pulley or an origin, or a muscle pushed off its force-length
    curves, raises :class:`pineye.patient.PatientFileError`. Bad arguments raise ValueError.
    ``generate_patient(0.0)`` is the shipped ``urdf/emmetropic.urdf``.

    The modelling choices of a grown globe (module docstring; every one but
    ``rotation_centre`` is the identity on the emmetropic globe): ``growth`` ``"centre"`` (default) or ``"posterior"``;
    ``muscles`` ``"adapted"`` (default: serial-sarcomere adaptation keeps each muscle's
    primary-gaze l/l_opt) or ``"reference"``; ``pulley_position`` ``"orbit"`` (default) or
    ``"myopic"`` (the LR pulley displaced as in myopic strabismus fixus MRI);
    ``rotation_centre`` ``"geometric"`` (default: the globe turns about its geometric centre)
    or ``"measured"`` (:func:`measured_globe_centre`: Clark & Demer's MRI offset, with its
    derived axial-length slope; NOT the identity on the emmetropic globe, whose reference
    must then be made with the same option).
    Measurements: ``insertion_mm`` {rectus: limbus-to-insertion arc, mm} places those
    insertions on their meridians; ``pulley_offsets_mm`` {muscle: (dx, dy, dz) mm, x anterior,
    y up, z lateral of a right eye} moves pulleys as MRI measured them (after
    ``pulley_position``). Bad values raise InputError.
    """
    from ..checks import choice

    choice(insertions, "insertions", tuple(INSERTION_RULES))
    if not isinstance(side, str) or side not in ("right", "left"):
        raise InputError(f"side must be 'right' or 'left', got {side!r}")
    _check_choice(growth, GROWTH_RULES, "growth")
    _check_choice(muscles, MUSCLE_RULES, "muscles")
    _check_choice(pulley_position, PULLEY_RULES, "pulley_position")
    _check_choice(rotation_centre, ROTATION_CENTRES, "rotation_centre")
    arcs = _check_insertion_arcs(insertion_mm)
    offsets = _check_pulley_offsets(pulley_offsets_mm)
    given = [k for k, v in (("semi_axes_m", semi_axes_m), ("semi_axes_mm", semi_axes_mm),
                            ("axial_length_mm", axial_length_mm)) if v is not None]
    if len(given) > 1:
        raise InputError(f"give the globe shape once, got {' and '.join(given)}")
    refraction = _check_finite(refraction_d, "refraction_d") + 0.0  # -0.0 -> 0.0
    if given and refraction != 0:
        raise InputError(f"give the globe shape once, got refraction_d={refraction:+g} D "
                         f"and {given[0]}")

    base = reference_spec("right")
    old = base.semi_axes_m
    if semi_axes_m is not None:
        new = check_semi_axes(semi_axes_m, "semi_axes_m")
        shape = "measured semi-axes"
    elif semi_axes_mm is not None:
        from ..checks import vector

        in_m = vector(semi_axes_mm, "semi_axes_mm", 3, names=_AXIS_NAMES) * MM
        new = check_semi_axes(in_m, "semi_axes_mm")
        shape = "measured semi-axes"
    elif axial_length_mm is not None:
        new = semi_axes_from_axial_length(axial_length_mm, old[0])
        shape = (f"axial length {float(axial_length_mm):g} mm, height and width grown in "
                 "Atchison 2004 ratios")
    else:
        new = myopic_semi_axes(refraction, old[0])
        shape = f"refraction {refraction:+.2f} D with Atchison 2004 growth rates"

    if name is None:
        name = _default_name(refraction, semi_axes_m is not None or semi_axes_mm is not None,
                             None if axial_length_mm is None else float(axial_length_mm))
    if not isinstance(name, str) or len(name) > 100 or not _NAME_RE.fullmatch(name):
        raise InputError(f"name must be letters, digits and _ . + - only, got {name!r}")

    carried = carry_insertions([m.insertion for m in base.muscles], old, new, insertions)
    names = [m.name for m in base.muscles]
    if arcs:
        idx = [names.index(k) for k in arcs]
        carried = np.array(carried)
        carried[idx] = place_insertions(carried[idx], new, [arcs[k] * MM for k in arcs])
    spec_muscles = [dataclasses.replace(m, insertion=p) for m, p in zip(base.muscles, carried)]
    notes, extra_sources = [], {}
    anatomy = None
    delta_axial = new[0] - old[0]  # m, the axial semi-axis' growth
    if growth == "posterior" and delta_axial != 0:
        # Corneal apex orbit-fixed: the globe (and its centre of rotation) moves back by the
        # semi-axis' growth; in the globe-centred frame the orbit moves forward by as much.
        shift = np.array([delta_axial, 0.0, 0.0])
        spec_muscles = [dataclasses.replace(m, origin=m.origin + shift, pulley=m.pulley + shift)
                        for m in spec_muscles]
        notes.append(f"corneal apex orbit-fixed (globe centre {delta_axial / MM:+.2f} mm "
                     "posterior)")
        anatomy = anatomy or myopic_anatomy()
        extra_sources["growth"] = ("posterior growth, cornea held (an alternative; the "
                                   "default follows " + anatomy["globe_position"]["_source"]
                                   + ")")
    if pulley_position == "myopic" and delta_axial != 0:
        anatomy = anatomy or myopic_anatomy()
        d = anatomy["lr_pulley_displacement"]
        scale = 2 * delta_axial / MM / d["axial_elongation_mm"]["value"]
        direction = np.array(d["direction_right_eye"]["value"], dtype=float)
        move = d["displacement_mm"]["value"] * scale * MM * direction / np.linalg.norm(direction)
        i = names.index("LR")
        spec_muscles[i] = dataclasses.replace(spec_muscles[i],
                                              pulley=spec_muscles[i].pulley + move)
        notes.append(f"LR pulley displaced {np.linalg.norm(move) / MM:.2f} mm temporocaudally")
        extra_sources["pulley_position"] = d["_source"]
    for key, v in offsets.items():
        i = names.index(key)
        spec_muscles[i] = dataclasses.replace(spec_muscles[i],
                                              pulley=spec_muscles[i].pulley + v * MM)
    if offsets:
        notes.append("measured pulley offsets " + ", ".join(
            f"{k} ({' '.join(f'{c:+g}' for c in v)}) mm" for k, v in offsets.items()))
        extra_sources["pulley_offsets"] = "measured (MRI), given by the user"
    if arcs:
        notes.append("measured insertions " + ", ".join(f"{k} {v:g} mm" for k, v in arcs.items())
                     + " from the limbus")
        extra_sources["insertion_distances"] = "measured (calipers or OCT), given by the user"
    ref_paths = _primary_paths(dataclasses.replace(m, insertion=p) for m, p in zip(
        base.muscles, carry_insertions([m.insertion for m in base.muscles], old, old)))
    paths = _primary_paths(spec_muscles)
    if muscles == "adapted" and not np.array_equal(paths, ref_paths):
        # Serial sarcomere adaptation: the fibre keeps its primary-gaze l/l_opt; the tendon
        # does not change.
        adapted = []
        for m, length, ref_length in zip(spec_muscles, paths, ref_paths):
            ratio = (ref_length - m.tendon_slack_length_m) / m.optimal_fibre_length_m
            adapted.append(dataclasses.replace(
                m, optimal_fibre_length_m=float((length - m.tendon_slack_length_m) / ratio)))
        spec_muscles = adapted
        notes.append("optimal fibre lengths adapted (primary-gaze l/l_opt of the reference eye)")
        anatomy = anatomy or myopic_anatomy()
        extra_sources["muscles"] = anatomy["sarcomere_adaptation"]["_source"]
    centre = (0.0, 0.0, 0.0)
    if rotation_centre == "measured":
        # The globe keeps its place in the orbit (origins and pulleys are measured from the
        # globe centre); the pivot moves to the measured centre of rotation, which becomes the
        # frame's origin: every point is translated by the geometric centre's offset from it.
        # After the adaptation: a translation changes no path length.
        anatomy = anatomy or myopic_anatomy()
        offset = measured_globe_centre(2 * delta_axial / MM, anatomy)
        spec_muscles = [dataclasses.replace(m, origin=m.origin + offset, pulley=m.pulley + offset,
                                            insertion=m.insertion + offset)
                        for m in spec_muscles]
        centre = tuple(float(v) for v in offset)
        notes.append(f"centre of rotation {offset[2] / MM:.2f} mm nasal and "
                     f"{offset[0] / MM:.2f} mm posterior of the geometric centre (measured)")
        extra_sources["rotation_centre"] = anatomy["rotation_centre"]["_source"]
    muscles_out = tuple(spec_muscles)
    rule_text = ("kept at their arc distance from the limbus (corneal margin, "
                 f"{LIMBUS_RADIUS_M * 2e3:.1f} mm diameter) along their meridian"
                 if insertions == "arc" else "scaled with the globe")
    a, b, c = (v / MM for v in new)
    growth = atchison_growth()
    spec = PatientSpec(
        name=name,
        side="right",
        semi_axes_m=tuple(new),
        globe_centre_m=centre,
        muscles=muscles_out,
        orbital_k_linear=base.orbital_k_linear,
        orbital_k_cubic=base.orbital_k_cubic,
        passive_scale=base.passive_scale,
        globe_mass_kg=base.globe_mass_kg,
        description=(f"{side.capitalize()} eye, {shape}: globe semi-axes {a:.3f} x {b:.3f} x "
                     f"{c:.3f} mm (axial x vertical x horizontal); insertions {rule_text}; "
                     "origins and pulleys orbit-fixed (UPAT v4)"
                     + "".join(f"; {n}" for n in notes)),
        sources={**base.sources,
                 "globe_shape": growth["_source"].split(" Copied from")[0],
                 "insertions": (f"rule {insertions}: " + (
                     "limbus-to-insertion arc kept; SD-OCT limbus-insertion distances are "
                     "uncorrelated with axial length" if insertions == "arc" else
                     "insertions scaled with the globe")),
                 **extra_sources},
    )
    if side == "left":
        spec = mirrored(spec)
    load_patient_text(to_urdf(spec), where=f"generated patient {name!r} ({shape})")
    return spec


def write_patient_file(spec: PatientSpec, path, force: bool = False) -> Path:
    """Write ``spec`` as a patient URDF at ``path`` (validated first); return the path.

    Refuses to overwrite an existing file (FileExistsError) unless ``force=True``. The file
    is validated by :func:`pineye.patient.load_patient_text` before anything is written, so
    an inconsistent spec raises PatientFileError and leaves no file behind.
    """
    from ..outputs import check_output_file, write_text

    checked = check_output_file(path, force, "patient file")  # the raw path: "dir/" refused
    if not isinstance(spec, PatientSpec):
        raise InputError(f"spec must be a PatientSpec, got {type(spec).__name__}")
    text = to_urdf(spec)
    load_patient_text(text, where=f"patient {spec.name!r} for {checked}")
    write_text(path, text, force, "patient file")
    return checked


def regenerate_shipped_variants(directory) -> dict[str, Path]:
    """Write the shipped patients (``SHIPPED_VARIANTS``: emmetropic, -3, -6, -9 D, default
    rule) into ``directory``, overwriting them; return {file name: path}."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = {}
    for filename, refraction in SHIPPED_VARIANTS.items():
        spec = generate_patient(refraction, name=filename.removesuffix(".urdf"))
        written[filename] = write_patient_file(spec, directory / filename, force=True)
    return written
