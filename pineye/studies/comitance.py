r"""Comitance across the field: which comitant (innervational) pathology, and why a surgery's
effect changes with gaze (issue 13).

**Three readings of a comitant deviation.** All give the patient's eye normal muscles and
abnormal innervation, and all put it at the measured deviation in primary gaze:

* ``position`` (the default, :mod:`pineye.model.innervation`): the horizontal recti receive
  the healthy twin's command for the gaze + delta, the cyclovertical muscles the command
  for the eye's own orbital position (a fixed point). Comitant before surgery by
  construction; after surgery the cyclovertical share follows the eye.
* ``gaze`` (the former default): the eye receives the twin's whole command for its gaze +
  delta, the cyclovertical muscles' share of an abducted gaze included, before and after
  surgery.
* ``constant``: the eye receives the command for its gaze plus
  :math:`\Delta a = a(\delta) - a(0)`, the primary-gaze difference, clipped to [0, 1] (a tonic
  vergence-like offset added to every version command).

**Two paths of the recessed muscle.** ``free`` (the model's straight path): a straight
segment from the pulley to the recessed insertion, which behind the centre of rotation
gains a vertical moment arm in up and down gaze. ``held``
(:func:`pineye.model.insertions.held_at`): the path keeps the unoperated line of action and
is shorter by the recession's arc, as a path held on the globe by its pulley would be.

**By source** (:meth:`ComitanceStudy.sources`): at the same surgery, the former model's
post-operative figures (whole command, free path) = the construction's share (whole
command minus own-position share) + the path's share (free minus held) + what is left with
both removed.

The evidence that decides: basic exotropia is comitant before surgery (only 3 of 40 had a
true lateral incomitance > 5 PD: Repka & Arnoldi 1991, J Pediatr Ophthalmol Strabismus
28:125), and LR recession does not induce lateral incomitance (Yoon & Kim 2014, Br J
Ophthalmol 98:1404; their criterion: a decrease of > 5 PD of the exodeviation in lateral
gaze).

**The mechanism** (:func:`comitance_study`). At each gaze the patient's eye is held by its
command a at its pre-operative position :math:`R_0` (the equilibrium of the unoperated eye).
The surgery changes the net torque there by :math:`\Delta\tau` (N·m, the abducting component
of :math:`\tau_{post}(R_0, a) - \tau_{pre}(R_0, a)`), and the operated eye's horizontal
stiffness at :math:`R_0` is

.. math:: k = -\frac{\partial \tau_{abd}}{\partial \theta}
          = k_{orbit} + \sum_i k_i \quad (\text{N·m/rad}),

:math:`\theta` the abduction about the head's vertical axis, :math:`k_{orbit}` from the
orbital tissue (:math:`k_1 + 3 k_3 q^2` per axis) and :math:`k_i` from muscle i (its tension
slope times its moment arm, plus its tension times the moment arm's change). The first Newton
step from :math:`R_0` gives the linear correction :math:`\Delta\theta \approx \Delta\tau / k`
(rad); the study reports it beside the exact post-operative equilibrium. A surgery is
comitant when :math:`\Delta\tau / k` is the same in every gaze: the drift of the post-operative
table away from its primary-gaze value is the variation of the torque removed and of the
stiffness (which source of it) over the field.

The same split is made about the elevation axis in primary, up and down gaze (the vertical
rows). The secant split is exact for every row; it reads as a stiffness where the correction
turns the eye about that axis alone. In the vertical rows of a horizontal surgery the eye also
turns horizontally, and the coupling of that turn into the vertical torque is part of the
secant; the torque change at R0 is then the clean quantity.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..checks import require_finite
from ..errors import SolverError
from ..records import Record
from ..model.patient import MUSCLES, PULLEYS
from ..model.insertions import held_at
from ..model.plant import muscle_torques, orbital_torque
from ..model.rotations import exp_so3
from ..solvers.equilibrium import equilibrium_deviation, require_stable
from ..solvers.versions import (DEFAULT_LATERAL_DEG, eye_command, gaze_axis, gaze_table,
                                nine_gaze_positions, version_angles)
from ..surgery.cases import eyes_in_version
from ..surgery.pathology import PATHOLOGIES
from ..surgery.procedures import PROCEDURES, plan_procedure
from . import add_model_arguments

OFFSET_KINDS = ("gaze", "constant")  # how the offset enters (EyeInVersion.offset_kind)
#: the readings of a comitant command compared: (name, offset kind, command rule)
READINGS = (("position", "gaze", "position"), ("gaze", "gaze", "gaze"),
            ("constant", "constant", "gaze"))
READING_NAMES = tuple(r[0] for r in READINGS)
OFFSET_TITLES = {"position": "recti gaze+offset, cyclovert. own (default)",
                 "gaze": "whole command for gaze + offset",
                 "constant": "constant innervation offset"}
#: the recessed muscle's path: a free straight segment to the recessed insertion (the
#: default) or held where the unoperated insertion held it (pineye.model.insertions.held_at)
GEOMETRIES = ("free", "held")
NM_TO_NMM = 1e3
MIN_SECANT_STEP_RAD = 1e-5  # below this correction the secant stiffness is not reported


def _torque_sources(R, activations, patient, axis):
    """Torque (N·m) along ``axis`` of each muscle (6,) and of the orbit at rotation R."""
    return muscle_torques(R, activations, patient) @ axis, orbital_torque(R, patient) @ axis


def _tangent_stiffness(R0, activations, patient, axis):
    """The eye's stiffness about ``axis`` at R0 (N·m/rad): -d(torque along axis)/d(turn),
    per muscle (6,) and of the orbit."""
    turned = lambda t: _torque_sources(exp_so3(axis * t) @ R0, activations, patient, axis)
    d_muscles, d_orbit = jax.jacfwd(turned)(0.0)
    return -d_muscles, -d_orbit


_stiffness = jax.jit(_tangent_stiffness)
_sources = jax.jit(_torque_sources)


@dataclass(frozen=True)
class GazeMechanism(Record):
    """What the surgery does to the patient's eye at one gaze, its command held."""

    position: str
    component: str  # "horizontal" (abduction +) or "vertical" (elevation +)
    gaze_horizontal_deg: float  # head-referenced target
    gaze_vertical_deg: float
    preop_angle_deg: float  # the unoperated eye's abduction (or elevation) under its command
    torque_change_nmm: float  # abducting (elevating) torque the surgery adds there (N·mm)
    torque_change_by_muscle_nmm: dict
    correction_deg: float  # the exact post-operative equilibrium minus the pre-operative
    # secant stiffness of the operated eye over the correction (N·m/rad x 1e3): torque change
    # / correction, and each source's share (its torque change from R0 to R1 / correction)
    # (None where the correction is below MIN_SECANT_STEP_RAD)
    secant_stiffness_nmm_per_rad: float | None
    secant_orbit_nmm_per_rad: float | None
    secant_by_muscle_nmm_per_rad: dict | None
    # tangent stiffness at R0 and the first Newton step torque change / tangent stiffness
    stiffness_nmm_per_rad: float
    stiffness_orbit_nmm_per_rad: float
    stiffness_by_muscle_nmm_per_rad: dict
    linear_correction_deg: float


@dataclass(frozen=True)
class ComitanceStudy(Record):
    """Pre- and post-operative horizontal deviations (PD, + exo) in primary and lateral gaze
    for both readings of a comitant deviation, and the mechanism at each gaze."""

    description: str
    deviation_pd: float
    kind: str
    side: str
    lateral_deg: float
    force_law: str
    objective: str
    paths: str
    tone: float
    tables: dict  # offset kind -> {"preop": {position: H PD}, "postop": {position: H PD}}
    # offset kind -> {"preop": {position: V PD}, "postop": ...} in primary, up and down gaze
    # (+ = the charted, patient eye hyper)
    vertical_tables: dict
    # reading/geometry -> {"preop": deg, "postop": deg}: torsion in primary gaze
    torsion_primary: dict
    offset_kind: str  # the reading the mechanism rows are for
    geometry: str  # the recessed path the mechanism rows are for (held | free)
    mechanism: tuple  # GazeMechanism (the patient's eye): horizontal in primary and lateral
    # gaze, vertical in primary, up and down gaze
    notes: list

    def drift_pd(self, key: str) -> dict:
        """Post-operative abduction and adduction minus primary (PD) for one reading/path
        (``"position/free"`` is the default model; a bare reading name means its free path)."""
        post = self.tables[key if "/" in key else f"{key}/free"]["postop"]
        abd, add = ("right", "left") if self.side == "right" else ("left", "right")
        return {"abduction": post[abd] - post["primary"],
                "adduction": post[add] - post["primary"]}

    def sources(self) -> dict:
        """The post-op figures split by source (PD), at the same surgery: ``construction`` =
        the former command (whole command for gaze + offset) minus the default (the
        cyclovertical share of the eye's own position), both on the model's free path;
        ``path`` = the default minus the same with the recessed path held where the
        unoperated insertion held it (what the free path's geometry adds); ``left`` = what
        remains with both removed (the held path's figure). construction + path + left =
        the former model's figure. Keys: vertical primary / up / down, drift abduction /
        adduction, horizontal primary."""
        def figures(key):
            v, d = self.vertical_tables[key]["postop"], self.drift_pd(key)
            return {"V primary": v["primary"], "V up": v["up"], "V down": v["down"],
                    "drift abd": d["abduction"], "drift add": d["adduction"],
                    "H primary": self.tables[key]["postop"]["primary"]}
        old, new, held = (figures(k) for k in ("gaze/free", "position/free", "position/held"))
        return {k: {"former": old[k], "construction": old[k] - new[k],
                    "path": new[k] - held[k], "left": held[k]} for k in old}

    def record_items(self) -> dict:
        """The fields, then ``drift_pd`` and ``sources_pd`` (the derived figures, PD)."""
        return {**super().record_items(), "drift_pd": {k: self.drift_pd(k) for k in self.tables},
                "sources_pd": self.sources()}


def _eyes(case, operations, reading, geometry):
    _, offset_kind, rule = next(r for r in READINGS if r[0] == reading)
    out = []
    for e in eyes_in_version(case, operations):
        eye = held_at(e.eye, e.healthy) if geometry == "held" else e.eye
        out.append(dataclasses.replace(e, eye=eye, offset_kind=offset_kind, command_rule=rule))
    return tuple(out)


def _tables(case, operations, positions, reading, geometry, cache):
    rows = gaze_table(version_angles(positions, _eyes(case, operations, reading, geometry),
                                     cache))
    return ({r.position: r.horizontal_pd for r in rows if r.gaze_vertical_deg == 0.0},
            {r.position: r.vertical_pd for r in rows if r.gaze_horizontal_deg == 0.0},
            {r.position: r.torsion_deg for r in rows if r.position == "primary"})


def _mechanism_row(pos, component, a, R0, R1, angle0, angle1, pre, post, axis):
    """One GazeMechanism: the torque change along ``axis`` at R0, the secant stiffness over
    the correction R0 -> R1 by source, the tangent stiffness at R0 and the Newton step."""
    (m_pre, _), (m0, o0), (m1, o1) = ((np.asarray(m), float(o)) for m, o in
                                      (_sources(R0, a, pre, axis), _sources(R0, a, post, axis),
                                       _sources(R1, a, post, axis)))
    removed = m0 - m_pre  # the surgery changes the muscles' torque only
    k_muscles, k_orbit = (np.asarray(x) for x in _stiffness(R0, a, post, axis))
    k_total = float(k_orbit + np.sum(k_muscles))
    step = angle1 - angle0
    secant = dict(secant_stiffness_nmm_per_rad=None, secant_orbit_nmm_per_rad=None,
                  secant_by_muscle_nmm_per_rad=None)
    if abs(step) >= MIN_SECANT_STEP_RAD:  # a secant over no rotation is undefined
        sec_m, sec_o = -(m1 - m0) / step, -(o1 - o0) / step
        secant = dict(
            secant_stiffness_nmm_per_rad=float(sec_o + np.sum(sec_m)) * NM_TO_NMM,
            secant_orbit_nmm_per_rad=sec_o * NM_TO_NMM,
            secant_by_muscle_nmm_per_rad={m: float(x) * NM_TO_NMM
                                          for m, x in zip(MUSCLES, sec_m)})
    return GazeMechanism(
        position=pos.name, component=component, gaze_horizontal_deg=float(pos.horizontal_deg),
        gaze_vertical_deg=float(pos.vertical_deg), preop_angle_deg=math.degrees(angle0),
        torque_change_nmm=float(np.sum(removed)) * NM_TO_NMM,
        torque_change_by_muscle_nmm={m: float(x) * NM_TO_NMM for m, x in zip(MUSCLES, removed)},
        correction_deg=math.degrees(step),
        **secant,
        stiffness_nmm_per_rad=k_total * NM_TO_NMM,
        stiffness_orbit_nmm_per_rad=float(k_orbit) * NM_TO_NMM,
        stiffness_by_muscle_nmm_per_rad={m: float(x) * NM_TO_NMM
                                         for m, x in zip(MUSCLES, k_muscles)},
        linear_correction_deg=math.degrees(float(np.sum(removed)) / k_total))


def comitance_study(deviation_pd: float = 25.0, kind: str = "exo",
                    procedure: str = "unilateral", *, lateral_deg: float = DEFAULT_LATERAL_DEG,
                    offset_kind: str = "position", geometry: str = "free",
                    **plan_kwargs) -> ComitanceStudy:
    """Primary and lateral deviations before and after the planned ``procedure`` for both
    readings of a comitant deviation, and at each gaze the torque the surgery changes and the
    stiffness that turns it into rotation (module docstring). ``plan_kwargs`` go to
    :func:`pineye.surgery.procedures.plan_procedure` (patient, force_law, objective, paths,
    pulleys, tone, recession_mm, ...). The mechanism rows are for the patient's eye."""
    from ..checks import choice

    choice(offset_kind, "offset kind", READING_NAMES)
    choice(geometry, "path geometry", GEOMETRIES)
    result = plan_procedure(deviation_pd, kind, procedure, lateral_deg=lateral_deg,
                            **plan_kwargs)
    positions = nine_gaze_positions(lateral_deg)[:5]  # primary, right, left, up, down
    ops = result.operations_performed()
    case = result.case
    cache = case.cache()  # the healthy twins' commands, solved once for every table
    tables, vertical, torsion = {}, {}, {}
    for name in READING_NAMES:
        h_pre, v_pre, t_pre = _tables(case, (), positions, name, "free", cache)
        for g in GEOMETRIES if name != "constant" else ("free",):
            h_post, v_post, t_post = _tables(case, ops, positions, name, g, cache)
            key = f"{name}/{g}"
            tables[key] = {"preop": h_pre, "postop": h_post}
            vertical[key] = {"preop": v_pre, "postop": v_post}
            torsion[key] = {"preop": t_pre["primary"], "postop": t_post["primary"]}
    pre_eye, post_eye = (next(e for e in _eyes(case, o, offset_kind, geometry)
                              if e.role == "patient") for o in ((), ops))
    h = np.array([p.horizontal_deg for p in positions])
    v = np.array([p.vertical_deg for p in positions])
    start, acts, _, _ = eye_command(pre_eye, h, v, cache)
    side = float(pre_eye.eye.side)
    rows = []
    for k, pos in enumerate(positions):
        a = jnp.asarray(acts[k])
        eq0, angles0 = equilibrium_deviation(a, pre_eye.eye, jnp.asarray(start[k]))
        R0 = require_stable(eq0, f"the unoperated eye at {pos.name} gaze").rotation
        eq1, angles1 = equilibrium_deviation(a, post_eye.eye, R0)
        require_stable(eq1, f"the operated eye at {pos.name} gaze")
        R1 = eq1.rotation
        for component, c in (("horizontal", 0), ("vertical", 1)):
            if (c == 0 and pos.vertical_deg != 0.0) or (c == 1 and pos.horizontal_deg != 0.0):
                continue
            rows.append(_mechanism_row(pos, component, a, R0, R1, float(angles0[c]),
                                       float(angles1[c]), pre_eye.eye, post_eye.eye,
                                       gaze_axis(component, side)))
    patient = case.patient_eye.model.patient
    notes = ["the fellow eye fixes each target; deviations are of the patient's eye "
             "(Hering's law, fellow eye = the patient eye's healthy twin)"]
    notes.append("vertical rows: the secant includes the coupling of the horizontal "
                 "correction into the vertical torque; the torque change is the clean quantity")
    if len(case.eyes) > 1:
        notes.append("both eyes are operated: the tables are the relative deviation, the "
                     "mechanism rows the patient's eye alone")
    study = ComitanceStudy(
        description=result.description, deviation_pd=float(deviation_pd), kind=kind,
        side=case.patient_eye.model.side, lateral_deg=float(positions[1].horizontal_deg),
        vertical_tables=vertical, torsion_primary=torsion, geometry=geometry,
        force_law=patient.law.name, objective=patient.objective.name, paths=patient.paths,
        tone=float(case.tone), tables=tables, offset_kind=offset_kind, mechanism=tuple(rows),
        notes=notes)
    require_finite(study, "comitance study", SolverError)
    return study


# ----------------------------------------------------------------------------- CLI


def format_comitance_study(s: ComitanceStudy) -> str:
    what = {"exo": "exotropia", "eso": "esotropia"}[s.kind]
    abd, add = ("right", "left") if s.side == "right" else ("left", "right")
    lines = [f"pineye study comitance: {s.deviation_pd:g} PD {what}, {s.description}; force "
             f"law {s.force_law}, activation objective {s.objective}, muscle paths {s.paths}, "
             f"tone {s.tone:.6g}",
             f"  horizontal deviation PD (+ exo / - eso), {s.side} eye charted, lateral gaze "
             f"{s.lateral_deg:g} deg:",
             f"  {'comitant command (cyclovertical share)':44s} | path | pre-op prim / abd / "
             "add | post-op prim / abd / add | drift abd / add | post-op V prim / up / down "
             "| T prim"]
    for name in READING_NAMES:
        for g in GEOMETRIES if name != "constant" else ("free",):
            key = f"{name}/{g}"
            pre, post = s.tables[key]["preop"], s.tables[key]["postop"]
            d, vt = s.drift_pd(key), s.vertical_tables[key]["postop"]
            title = OFFSET_TITLES[name] if g == "free" else ""
            lines.append(
                f"  {title:44s} | {g:4s} | {pre['primary']:+6.2f} {pre[abd]:+6.2f} "
                f"{pre[add]:+6.2f}    | {post['primary']:+6.2f} {post[abd]:+6.2f} "
                f"{post[add]:+6.2f}    | {d['abduction']:+6.2f} {d['adduction']:+6.2f}  | "
                f"{vt['primary']:+6.2f} {vt['up']:+6.2f} {vt['down']:+6.2f}       | "
                f"{s.torsion_primary[key]['postop']:+5.2f}")
    vt = s.vertical_tables["position/free"]["preop"]
    lines.append("  pre-op vertical PD prim / up / down (default): "
                 + " ".join(f"{vt[q]:+6.2f}" for q in ("primary", "up", "down")))
    lines.append("  by source, PD (same surgery): former (whole command, free path) = "
                 "construction (cyclovertical share) + path (free minus held) + left (held)")
    for k, v in s.sources().items():
        lines.append(f"    {k:10s} {v['former']:+7.2f} = {v['construction']:+7.2f} + "
                     f"{v['path']:+7.2f} + {v['left']:+7.2f}")
    lines += [
              "",
              f"  the surgery at each gaze ({OFFSET_TITLES[s.offset_kind]}, {s.geometry} path), "
              "the patient's eye under its pre-op command held: the torque it adds at the "
              "pre-op position (N·mm),",
              "  the correction (deg) = torque / the operated eye's secant stiffness over the "
              "correction (N·mm/rad), by source; and the first Newton step",
              "  (torque / tangent stiffness at the pre-op position)"]
    for component, sign in (("horizontal", "abduction"), ("vertical", "elevation")):
        lines.append(f"  {component} (+ = {sign})  eye deg | torque | correction = torque / "
                     "secant = orbit + " + " + ".join(f"{m:>5s}" for m in MUSCLES)
                     + " | tangent  step")
        for r in (r for r in s.mechanism if r.component == component):
            name = {abd: "abd", add: "add"}.get(r.position, r.position[:4])
            gaze = r.gaze_horizontal_deg if component == "horizontal" else r.gaze_vertical_deg
            if r.secant_by_muscle_nmm_per_rad is None:
                secant = f"{'-':>6s} = " + " + ".join(f"{'-':>5s}" for _ in range(7))
            else:
                secant = (f"{r.secant_stiffness_nmm_per_rad:6.2f} = "
                          f"{r.secant_orbit_nmm_per_rad:5.2f} + "
                          + " + ".join(f"{r.secant_by_muscle_nmm_per_rad[m]:+5.2f}"
                                       for m in MUSCLES))
            lines.append(f"  {name:5s} {gaze:+4.0f}            {r.preop_angle_deg:+7.2f} | "
                         f"{r.torque_change_nmm:+6.3f} | {r.correction_deg:+7.2f} = {secant} | "
                         f"{r.stiffness_nmm_per_rad:6.2f} {r.linear_correction_deg:+6.2f}")
    lines += [f"  note: {n}" for n in s.notes]
    return "\n".join(lines)


def add_arguments(p) -> None:
    p.add_argument("--deviation", type=float, required=True, metavar="PD",
                   help="measured primary-gaze deviation, prism dioptres (> 0)")
    kind = p.add_mutually_exclusive_group(required=True)
    kind.add_argument("--exo", dest="kind", action="store_const", const="exo",
                      help="exotropia (LR recession)")
    kind.add_argument("--eso", dest="kind", action="store_const", const="eso",
                      help="esotropia (MR recession)")
    p.add_argument("--procedure", choices=PROCEDURES,
                   default="unilateral", help="the planned surgery (default: unilateral)")
    p.add_argument("--recession", type=float, default=None, metavar="MM",
                   help="unilateral: recession to simulate, mm (default: the planned one on "
                        "the 0.5 mm grid)")
    p.add_argument("--offset", choices=READING_NAMES, default="position",
                   help="comitant reading the mechanism rows are for (default: position)")
    p.add_argument("--geometry", choices=GEOMETRIES, default="free",
                   help="the recessed path the mechanism rows are for (default: free, the "
                        "model's)")
    p.add_argument("--lateral", type=float, default=DEFAULT_LATERAL_DEG, metavar="DEG",
                   help=f"lateral gaze, deg (default {DEFAULT_LATERAL_DEG:g})")
    p.add_argument("--patient", default=None, help="patient URDF (default: the bundled "
                   "emmetropic eye)")
    p.add_argument("--pulleys", choices=PULLEYS, default="active")
    p.add_argument("--pathology", choices=PATHOLOGIES,
                   default="comitant", help="what explains the deviation (default: comitant; "
                   "the two readings differ only for it)")
    add_model_arguments(p)


def main(args) -> str:
    extra = {} if args.recession is None else {"recession_mm": args.recession}
    s = comitance_study(args.deviation, args.kind, args.procedure, lateral_deg=args.lateral,
                        offset_kind=args.offset, geometry=args.geometry, patient=args.patient, pulleys=args.pulleys,
                        pathology=args.pathology,
                        force_law=args.force_law, objective=args.objective, paths=args.paths,
                        tone=args.tone, **extra)
    return s.to_json(indent=2) if args.json else format_comitance_study(s)
