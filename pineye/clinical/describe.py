"""A readable account of a patient's plant: what ``pineye describe`` reports.

Per muscle at primary gaze: path length, normalised fibre length, f_A and f_P, the passive
force, the moment-arm vector (torque per newton of tension) about the head's x, y, z axes and
the actions it implies; the net passive torque at primary gaze; and each rectus's torque-axis
tilt fraction in +-20 deg orthogonal gaze for no pulley, fixed and active pulleys
(tilt of the torque axis / gaze angle; 0.5 is Listing's half-angle, Raphan 1998).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..model.patient import MUSCLES, PULLEYS, RECTI, PatientModel, PatientSpec
from ..model.plant import muscle_state, net_torque
from ..model.rotations import exp_so3
from ..errors import InputError
from ..records import Record

TILT_GAZE_DEG = 20.0
# Gaze rotation axis orthogonal to each rectus's main action (head frame, right-eye signs):
# the horizontal recti are tested in vertical gaze (about z), the vertical recti in
# horizontal gaze (about y).
_ORTHOGONAL_AXIS = {"LR": (0.0, 0.0, 1.0), "MR": (0.0, 0.0, 1.0),
                    "SR": (0.0, 1.0, 0.0), "IR": (0.0, 1.0, 0.0)}

_state = jax.jit(muscle_state)


def actions_of(moment_arm, side: float = 1.0) -> dict[str, str]:
    """Clinical actions implied by a head-frame moment-arm (torque-axis) vector.

    Right-eye signs: +x rotation = extorsion, +y = adduction, +z = elevation; a left eye
    mirrors x and y.
    """
    tx, ty, tz = (float(v) for v in moment_arm)
    tx, ty = side * tx, side * ty
    return {
        "horizontal": "adducts" if ty > 0 else "abducts",
        "vertical": "elevates" if tz > 0 else "depresses",
        "torsional": "extorts" if tx > 0 else "intorts",
        "primary": ["torsional", "horizontal", "vertical"][int(np.argmax(np.abs([tx, ty, tz])))],
    }


def without_pulleys(patient):
    """Lines of action from insertion straight to origin: each pulley placed at its origin
    (a micrometre toward the insertion, so that the origin->pulley axis stays defined)."""
    toward = patient.insertion - patient.origin
    toward = toward / jnp.linalg.norm(toward, axis=1, keepdims=True)
    return patient.with_fixed_pulleys().replace(pulley=patient.origin + 1e-6 * toward)


def torque_axis_tilt(patient, muscle: str, gaze_deg: float = TILT_GAZE_DEG) -> dict:
    """How far the muscle's torque axis turns when the eye rotates by gaze_deg about the axis
    orthogonal to the muscle's main action, as fractions of the gaze angle.

    ``total``: the full angle between the primary and eccentric torque axes (the figure the
    reference geometry gives: LR at +-20 deg elevation ~0.55 with pulleys, ~0.85 without).
    ``in_plane``: the signed turn about the gaze-rotation axis only (Raphan's measure; + means
    with the eye), i.e. the part that Listing's half-angle rule speaks of.
    """
    i = MUSCLES.index(muscle)
    n = jnp.asarray(_ORTHOGONAL_AXIS[muscle])
    phi = math.radians(gaze_deg)

    def axis(R):
        arm = _state(R, jnp.zeros(6), patient).moment_arm[i]
        return arm / jnp.linalg.norm(arm)

    a0, a1 = axis(jnp.eye(3)), axis(exp_so3(phi * n))
    total = math.acos(min(1.0, float(jnp.dot(a0, a1)))) / abs(phi)
    p0, p1 = a0 - jnp.dot(a0, n) * n, a1 - jnp.dot(a1, n) * n
    in_plane = math.atan2(float(jnp.dot(jnp.cross(p0, p1), n)), float(jnp.dot(p0, p1))) / phi
    return {"total": total, "in_plane": in_plane}


def tilt_fractions(active_patient, gaze_deg: float = TILT_GAZE_DEG) -> dict:
    """{muscle: {"none"|"fixed"|"active": {"+20": tilt, "-20": tilt}}} for the four recti,
    each tilt a :func:`torque_axis_tilt` dict.

    ``active_patient`` must carry its active-pulley rule; the other two are derived from it.
    """
    variants = {
        "none": without_pulleys(active_patient),
        "fixed": active_patient.with_fixed_pulleys(),
        "active": active_patient,
    }
    return {m: {name: {f"{s * gaze_deg:+g}": torque_axis_tilt(p, m, s * gaze_deg)
                       for s in (1, -1)} for name, p in variants.items()} for m in RECTI}


def arcs_of_contact_mm(patient) -> dict:
    """Each rectus's arc of contact (mm) at primary gaze: the sclera the muscle lies on from
    its tangent point to its insertion on wrapped paths (:mod:`pineye.model.paths`, whatever
    the patient's own path choice). Kushner 1991 puts the LR's tangency point 9.5-14.4 mm
    behind its insertion. The globe is centred at ``globe_centre``, which is not the
    centre of rotation when that is offset."""
    from ..model.paths import with_paths

    arcs = _state(jnp.eye(3), jnp.zeros(6), with_paths(patient, "wrapped")).arc_of_contact
    return {m: float(arcs[MUSCLES.index(m)]) * 1e3 for m in RECTI}


@dataclass(frozen=True)
class MuscleAtPrimary(Record):
    """One muscle of a :class:`PatientDescription`, at primary gaze.

    Attributes: ``path_length_mm``: origin (through the pulley) to insertion (mm);
    ``fibre_length_norm``: fibre length over its optimal length (dimensionless);
    ``active_factor`` and ``passive_factor``: the force law's f_A and f_P at that length
    (dimensionless); ``passive_force_n``: the tension at zero activation (N);
    ``moment_arm_mm``: the torque per newton of tension about the head's x, y, z axes (mm,
    i.e. N·mm/N); ``actions``: the clinical actions it implies (``horizontal``,
    ``vertical``, ``torsional`` and the ``primary`` one, :func:`actions_of`);
    ``insertion_projection_mm``: the insertion's projection on the globe (mm, as the patient
    file states it); ``activation_holding_primary``: the healthy activation holding primary
    gaze (the planning QP, activation in [0, 1]); ``force_holding_primary_n``: the tension
    at that activation (N).
    """

    path_length_mm: float
    fibre_length_norm: float
    active_factor: float
    passive_factor: float
    passive_force_n: float
    moment_arm_mm: list[float]
    actions: dict[str, str]
    insertion_projection_mm: float
    activation_holding_primary: float
    force_holding_primary_n: float


@dataclass(frozen=True)
class PatientDescription(Record):
    """A patient's plant as ``pineye describe`` reports it (:func:`describe_patient`).
    ``to_dict``/``to_json``: :mod:`pineye.records` (``pineye describe --json``).

    Attributes: ``patient``: the patient's name; ``file``: its patient file (None: built in
    memory); ``side``: "right" or "left"; ``pulleys``: "active" or "fixed", the variant
    described; ``globe_semi_axes_mm``: the globe's semi-axes (axial, vertical, horizontal;
    mm); ``globe_centre_mm``: its geometric centre from the centre of rotation (x anterior,
    y up, z; mm); ``muscles``: muscle -> :class:`MuscleAtPrimary` (order MUSCLES);
    ``net_passive_torque_primary_nm``: the net passive torque at primary gaze (head x, y,
    z; N·m); ``torque_axis_tilt_fraction``: rectus -> pulley variant ("none", "fixed",
    "active") -> gaze ("+20", "-20" deg) -> {"total", "in_plane"}: the torque axis's tilt
    over the gaze angle (dimensionless; 0.5 = Listing's half-angle,
    :func:`torque_axis_tilt`); ``arc_of_contact_mm``: rectus -> its arc of contact at
    primary gaze on wrapped paths (mm, :func:`arcs_of_contact_mm`).
    """

    patient: str
    file: str | None
    side: str
    pulleys: str
    globe_semi_axes_mm: list[float]
    globe_centre_mm: list[float]
    muscles: dict[str, MuscleAtPrimary]
    net_passive_torque_primary_nm: list[float]
    torque_axis_tilt_fraction: dict[str, dict]
    arc_of_contact_mm: dict[str, float]


def _patient_model(patient) -> PatientModel:
    """A PatientModel from what the API accepts as a patient: a PatientModel, None (the
    bundled eye), a patient file path (str or os.PathLike) or a PatientSpec."""
    import os

    from ..model.patient import load_patient, load_patient_text, to_urdf

    if isinstance(patient, PatientModel):
        return patient
    if patient is None or isinstance(patient, (str, os.PathLike)):
        return load_patient(patient)
    if isinstance(patient, PatientSpec):
        return load_patient_text(to_urdf(patient), where=f"patient spec {patient.name!r}")
    raise InputError("describe_patient needs a PatientModel, a PatientSpec, a patient file "
                     f"path or None (the bundled eye), got {type(patient).__name__}")


def describe_patient(pm: PatientModel | PatientSpec | str | None = None,
                     pulleys: str = "active") -> PatientDescription:
    """The numbers ``pineye describe`` prints (:class:`PatientDescription`: units as each
    field says).

    ``pm``: a PatientModel loaded with active pulleys, a PatientSpec, a patient file path or
    None (the bundled eye); ``pulleys="fixed"`` describes its fixed variant.
    """
    pm = _patient_model(pm)
    if pm.pulleys != "active":
        raise InputError("describe_patient needs the patient loaded with active pulleys")
    if not isinstance(pulleys, str) or pulleys not in PULLEYS:
        raise InputError(f"pulleys must be 'active' or 'fixed', got {pulleys!r}")
    p = pm.patient if pulleys == "active" else pm.patient.with_fixed_pulleys()
    s = _state(jnp.eye(3), jnp.zeros(6), p)
    from ..surgery.stepwise import healthy_activations  # the planning tone and alpha

    act = healthy_activations(pm if pulleys == "active" else
                              dataclasses.replace(pm, patient=p, pulleys="fixed"))
    holding = _state(jnp.eye(3), jnp.asarray(act.activations), p)
    muscles = {}
    for i, m in enumerate(MUSCLES):
        arm_mm = np.asarray(s.moment_arm[i]) * 1e3
        muscles[m] = MuscleAtPrimary(
            path_length_mm=float(s.path_length[i]) * 1e3,
            fibre_length_norm=float(s.fibre_length_norm[i]),
            active_factor=float(s.active_factor[i]),
            passive_factor=float(s.passive_factor[i]),
            passive_force_n=float(s.tension[i]),
            moment_arm_mm=[float(v) for v in arm_mm],
            actions=actions_of(arm_mm, float(p.side)),
            insertion_projection_mm=float(pm.insertion_projection_m[i]) * 1e3,
            activation_holding_primary=float(act.activations[i]),
            force_holding_primary_n=float(holding.tension[i]),
        )
    tau = np.asarray(net_torque(jnp.eye(3), jnp.zeros(6), p))
    return PatientDescription(
        patient=pm.name,
        file=str(pm.path) if pm.path else None,
        side=pm.side,
        pulleys=pulleys,
        globe_semi_axes_mm=[float(v) * 1e3 for v in np.asarray(p.semi_axes)],
        globe_centre_mm=[float(v) * 1e3 for v in np.asarray(p.globe_centre)],
        muscles=muscles,
        net_passive_torque_primary_nm=[float(v) for v in tau],
        torque_axis_tilt_fraction=tilt_fractions(pm.patient),
        arc_of_contact_mm=arcs_of_contact_mm(p),
    )


def format_description(description: PatientDescription) -> str:
    """Plain-text table of :func:`describe_patient`'s numbers."""
    d = description.to_dict()
    lines = [
        f"patient {d['patient']} ({d['side']} eye, {d['pulleys']} pulleys)"
        + (f"  file: {d['file']}" if d["file"] else ""),
        "globe semi-axes (axial, vertical, horizontal): "
        + ", ".join(f"{v:.3f}" for v in d["globe_semi_axes_mm"]) + " mm",
    ] + ([] if not any(d.get("globe_centre_mm", ())) else [
        "geometric centre from the centre of rotation (x anterior, y up, z): "
        + ", ".join(f"{v:+.3f}" for v in d["globe_centre_mm"]) + " mm",
    ]) + [
        "",
        "primary gaze: passive force, and the healthy activations (planning QP) holding it:",
        f"{'muscle':<6} {'path mm':>8} {'l/l_opt':>8} {'f_A':>6} {'f_P':>7} {'F_pass N':>9} "
        f"{'a_hold':>7} {'F_hold N':>9} {'arm x,y,z (mm)':>23}  actions (primary first)",
    ]
    for m, v in d["muscles"].items():
        a = v["actions"]
        order = [a["primary"]] + [k for k in ("horizontal", "vertical", "torsional")
                                  if k != a["primary"]]
        arm = " ".join(f"{c:+7.2f}" for c in v["moment_arm_mm"])
        lines.append(
            f"{m:<6} {v['path_length_mm']:8.2f} {v['fibre_length_norm']:8.4f} "
            f"{v['active_factor']:6.3f} {v['passive_factor']:7.4f} {v['passive_force_n']:9.4f} "
            f"{v['activation_holding_primary']:7.3f} {v['force_holding_primary_n']:9.4f} "
            f"{arm:>23}  {', '.join(a[k] for k in order)}"
        )
    t = d["net_passive_torque_primary_nm"]
    lines += [
        "",
        "net passive torque at primary gaze (head x, y, z): "
        + ", ".join(f"{v * 1e3:+.4f}" for v in t) + " N·mm",
        "arc of contact at primary gaze if the recti wrapped the globe (paths are straight): "
        + ", ".join(f"{m} {v:.2f} mm" for m, v in d.get("arc_of_contact_mm", {}).items()),
        "",
        "torque-axis tilt fraction in +-20 deg orthogonal gaze (tilt / gaze angle; 0.5 = "
        "Listing's half-angle)",
        "LR, MR in vertical gaze, SR, IR in horizontal gaze; cells: +20 / -20 deg",
    ]
    for key, title in (("total", "total angle between torque axes"),
                       ("in_plane", "signed turn about the gaze axis (+ = with the eye)")):
        kinds = next(iter(d["torque_axis_tilt_fraction"].values()))
        lines.append(f"  {title}:")
        lines.append(f"  {'muscle':<6} " + " ".join(f"{k:>15}" for k in kinds))
        for m, by_kind in d["torque_axis_tilt_fraction"].items():
            cells = [" / ".join(f"{t[key]:+.2f}" for t in vals.values()) for vals in by_kind.values()]
            lines.append(f"  {m:<6} " + " ".join(f"{c:>15}" for c in cells))
    return "\n".join(lines)
