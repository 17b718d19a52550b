r"""Procedures on one or two muscles: unilateral recession, bilateral recession, recess-resect.

**Resection** (the antagonist in recess-resect) is modelled as shortening the muscle-tendon
unit by the resected length s (m): the insertion stays where it is and the tendon slack length
drops, :math:`l_T \to l_T - s`, so at any gaze the fibres are stretched by s,
:math:`l = (L_{path} - l_T + s)/l_{opt}`. The optimal fibre length and F_max are unchanged
(the removed piece is treated as series tissue, not as sarcomeres in parallel or in series;
for resections larger than the model's tendon slack, e.g. MR 3.8 mm in the UPAT geometry,
l_T - s is negative: it is then only the offset of the path-length-to-fibre-length map).
Consequence, tested: on the ascending limb of f_A (l < 1, where the MR sits at primary gaze,
l = 0.87) both the passive and the active force of the resected muscle rise with s.

**Bilateral recession** (both LR for exotropia, both MR for esotropia). Each eye carries a
share of the deviation *angle*, :math:`\theta_i = f_i \arctan(PD/100)` with f = 1/2 by
default (Hunter: each muscle corrects half the deviation), and is modelled as its own patient
whose pathology (stepwise.fit_pathology) explains its share; the fellow eye is the same
patient model (its mirror image, so with the same numbers) unless a second patient file is
given. Each eye's recession zeroes its own primary-gaze torque (surgery.fit_recession); the
relative deviation is the sum of the two eyes' angles.

**Recess-resect** on the patient's eye (LR recession + MR resection for exotropia, MR
recession + LR resection for esotropia). Many (recession, resection) pairs zero the primary
deviation. The search is one-dimensional: for each resection s on the 0.5 mm surgical grid in
(0, cap_resect], the recession r(s) that zeroes the primary-gaze torque is solved by
Gauss-Newton (the jitted surgery.fit_recession on the resected eye); pairs with r(s) beyond
the recession cap, or with a resection that overcorrects on its own, are infeasible. Among
the feasible pairs the criterion picks one:

* ``"incomitance"`` (default): least lateral incomitance |H(right) - H(left)| at +-25 deg
  (clinical.lateral_incomitance), the model's comitance advantage of splitting the dose;
* ``"equal-dose"``: the pair whose recession and resection are closest in mm.

Caps: recessions from data/surgical_caps.csv (LR 10 mm, MR 6.5 mm), resections from
data/resection_caps.csv (MR 6 mm; Parks' method, Saleem 2013); both overridable.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import jax.numpy as jnp

from ..records import NOT_RECORDED, Record
from ..solvers.activation import DEFAULT_ALPHA
from ..solvers.versions import DEFAULT_LATERAL_DEG, gaze_table, lateral_positions, version_angles
from .cases import Case, EyeCase, case_from_plan, eyes_in_version, fit_eye, patient_label, unilateral_case
from .incomitance import IncomitanceReport, clinical_criteria, incomitance_for, lateral_incomitance
from .pathology import DEFAULT_PATHOLOGY
from .kernels import jit_fit_recession, jit_recession_chord, jit_resected
from .operations import GRID_MM, Operation, on_grid, recession_cap_mm, resection_cap_mm
from ..model.forcelaw import force_law_name
from ..model.patient import Patient
from ..model.objective import objective_name
from ..model.paths import paths_name
from .arguments import KINDS, check_pathology_input, check_recession_mm, resolve_patient
from .calibrations import model_keywords
from .planning import plan
from .results import Deviation, MuscleDose, PlanResult
from ..options import ModelOptions, split_options
from .recession import read_recession_fit
from .stepwise import MUSCLE_MASKS
from ..checks import choice, number, require_finite
from ..units import MM, rad_from_pd
from ..errors import InputError, NoSolutionError, Status

from ..choices import PROCEDURES  # noqa: E402  ("unilateral", "bilateral", "recess-resect")
#: The options each procedure takes (keyword names of plan_procedure); another procedure's
#: option is refused. The one table the command line and the web page read too.
PROCEDURE_OPTIONS = {"unilateral": ("recession_mm",),
                     "bilateral": ("fellow_patient", "share"),
                     "recess-resect": ("resect_cap_mm", "criterion")}
CRITERIA = ("incomitance", "equal-dose")
ANTAGONIST = {"LR": "MR", "MR": "LR"}


# ----------------------------------------------------------------------------- the model


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SplitCandidate(Record):
    """One recess-resect pair on the search grid (mm; PD at the exact recession)."""

    resection_mm: float
    recession_mm: float | None  # None when the fit diverged
    feasible: bool
    reason: str
    right_minus_left_pd: float | None
    primary_vs_lateral_pd: float | None


@dataclass(frozen=True)
class EyeShare(Record):
    """How one eye's pathology explains its share of the deviation: ``role`` ("patient" or
    "fellow"), ``patient`` and ``side`` of that eye, ``share_pd`` (PD) the part of the
    deviation it carries; ``pathology`` comitant: the command of gaze + ``offset_deg`` (deg)
    of abduction; otherwise ``pathology_muscle``'s F_max times ``force_ratio``
    (dimensionless; overacting: the operated ``muscle``; paretic: its antagonist)."""

    role: str
    patient: str
    side: str
    muscle: str  # the operated muscle
    share_pd: float
    force_ratio: float
    pathology: str = ""
    pathology_muscle: str | None = None
    offset_deg: float = 0.0

    def summary(self) -> str:
        if self.pathology == "comitant":
            return (f"innervational offset {self.offset_deg:+.2f} deg of abduction explains "
                    f"{self.share_pd:.2f} PD")
        return (f"{self.pathology_muscle or self.muscle} force x{self.force_ratio:.3f} "
                f"({self.pathology}) explains {self.share_pd:.2f} PD")


@dataclass(frozen=True)
class ProcedurePlan(PlanResult):
    """A plan for one procedure (:func:`plan_procedure`): doses, the deviation they leave,
    caps, lateral incomitance; one of the family of plan results
    (:class:`~pineye.surgery.results.PlanResult`). ``to_dict``/``to_json``: :mod:`pineye.records` (without
    ``case``, the in-memory eyes kept for the clinical outputs).

    Attributes: ``procedure`` ("unilateral", "bilateral", "recess-resect") and
    ``description`` (in words); ``patient``, ``side``, ``kind``, ``deviation_pd`` (PD),
    ``pulleys``, ``alpha`` (dimensionless), ``tone`` (activation): as in
    :class:`~pineye.surgery.results.Plan`; ``eyes``: one :class:`EyeShare` per operated
    eye (its share of the deviation, PD, and its pathology); ``doses``: one
    :class:`MuscleDose` per operated muscle (exact and 0.5 mm grid amounts, chord and cap,
    mm); ``residual``: the primary-gaze relative
    :class:`~pineye.surgery.results.Deviation` at the exact doses; ``rounded_residual``:
    at the grid doses (what the post-operative tables use); ``exceeds_cap``: a dose
    beyond its cap (as :attr:`Plan.exceeds_cap`); ``residual_at_cap``: the deviation left
    at the caps (None within them); ``criterion``: how a recess-resect pair was chosen (None otherwise);
    ``candidates``: the :class:`SplitCandidate` pairs searched; ``incomitance``: the
    :class:`~pineye.surgery.incomitance.IncomitanceReport` of the grid doses;
    ``advice``; ``assumptions``; ``wall_time_s`` (s); ``force_law``, ``paths``,
    ``objective``, ``pathology``: the model's choices.
    """

    procedure: str
    description: str
    patient: str
    side: str
    kind: str
    deviation_pd: float
    pulleys: str
    alpha: float
    tone: float
    eyes: list
    doses: list
    residual: Deviation
    rounded_residual: Deviation
    exceeds_cap: bool
    residual_at_cap: Deviation | None
    criterion: str | None
    candidates: list
    incomitance: IncomitanceReport
    advice: str
    assumptions: list
    wall_time_s: float = 0.0
    case: Case | None = field(default=None, repr=False, compare=False,
                              metadata=NOT_RECORDED)
    force_law: str = ""  # the muscle force law (pineye.model.forcelaw)
    paths: str = ""  # the muscle paths (pineye.model.paths)
    objective: str = ""  # the activation objective (pineye.model.objective)
    pathology: str = ""  # what explains the deviation (pineye.surgery.pathology)

    def operations_performed(self) -> tuple[Operation, ...]:
        """The rounded (0.5 mm grid, capped) operations the post-operative outputs use."""
        return tuple(Operation(d.eye, d.muscle, d.action, d.rounded_mm) for d in self.doses)


# ----------------------------------------------------------------------------- helpers


def _primary_deviation(case: Case, operations, cache) -> Deviation:
    angles = version_angles(lateral_positions()[:1], eyes_in_version(case, operations), cache)
    return Deviation.from_angles(angles.relative_rad[0])


def _fit_recession_mm(eye: Patient, activations, muscle: str):
    """(r* mm, ok, reason): the recession zeroing the primary-gaze torque of ``eye``."""
    mask = MUSCLE_MASKS[muscle]
    r, why = read_recession_fit(jit_fit_recession(eye, jnp.asarray(activations), mask))
    return r, why is None, why or ""


def _chord_mm(patient: Patient, muscle: str, amount_mm: float) -> float:
    mask = MUSCLE_MASKS[muscle]
    return float(jit_recession_chord(patient, mask, jnp.asarray(amount_mm * MM))) / MM


def _common(kind, deviation_pd, muscle, alpha, tone, solver="proxsuite", lateral_deg=None):
    from .arguments import check_solver_input
    from ..solvers.versions import check_gaze_angle

    alpha, tone, solver = check_solver_input(alpha, tone, solver)
    muscle = check_pathology_input(deviation_pd, kind, muscle)
    if lateral_deg is not None:
        check_gaze_angle(lateral_deg, "lateral_deg (incomitance gaze)")
    return muscle, tone, float(deviation_pd)


ASSUMPTION_TWIN = ("the fellow eye fixes; the innervation of each gaze is the one holding the "
                   "patient eye's healthy twin (same model, nominal forces) on target "
                   "(Hering's law with the twin simplification)")


def _result(procedure, description, case, pm, pulleys, eyes, doses, residual, rounded,
            within, at_caps, criterion, candidates, advice, assumptions, lateral_deg, cache,
            t_start) -> ProcedurePlan:
    ops = tuple(Operation(d.eye, d.muscle, d.action, d.rounded_mm) for d in doses)
    inc = incomitance_for(case, ops, description, lateral_deg, cache)
    result = ProcedurePlan(
        procedure=procedure, description=description, patient=patient_label(pm), side=pm.side,
        kind=case.kind, deviation_pd=case.deviation_pd, pulleys=pulleys, alpha=case.alpha,
        tone=case.tone, eyes=eyes, doses=doses, residual=residual, rounded_residual=rounded,
        exceeds_cap=not within, residual_at_cap=at_caps, criterion=criterion,
        candidates=candidates, incomitance=inc, advice=advice, assumptions=assumptions,
        wall_time_s=time.perf_counter() - t_start, case=case,
        force_law=force_law_name(pm.patient), paths=paths_name(pm.patient),
        objective=objective_name(pm.patient), pathology=case.patient_eye.pathology,
    )
    require_finite(result, f"{procedure} plan")
    return result


def _share(eye: EyeCase, side: str | None = None) -> EyeShare:
    return EyeShare(eye.role, patient_label(eye.model), eye.model.side if side is None else side,
                    eye.muscle, eye.share_pd, eye.force_ratio, eye.pathology,
                    eye.pathology_muscle or (None if eye.pathology == "comitant" else eye.muscle),
                    eye.offset_deg)


# ----------------------------------------------------------------------------- procedures


def plan_unilateral(deviation_pd: float, kind: str = "exo", *, muscle=None, patient=None,
                    cap_mm=None, pulleys="active", alpha=DEFAULT_ALPHA, tone=None,
                    solver="proxsuite", recession_mm: float | None = None,
                    lateral_deg: float = DEFAULT_LATERAL_DEG, pathology: str = DEFAULT_PATHOLOGY,
                    force_law: str | None = None,
                    objective: str | None = None,
                    paths: str | None = None) -> ProcedurePlan:
    """The one-muscle recession of planning.plan as a ProcedurePlan (with incomitance).
    ``recession_mm`` replaces the planned 0.5 mm grid amount in the post-operative outputs
    (it may not exceed the cap)."""
    from .arguments import KINDS, check_pathology_input, check_recession_mm, resolve_patient
    from .planning import plan
    from .results import Deviation

    t_start = time.perf_counter()
    _common(kind, deviation_pd, muscle, alpha, tone, solver, lateral_deg)
    p = plan(deviation_pd, kind, muscle=muscle, patient=patient, cap_mm=cap_mm,
             pulleys=pulleys, alpha=alpha, tone=tone, solver=solver, pathology=pathology,
             force_law=force_law, objective=objective, paths=paths)
    pm = resolve_patient(patient, pulleys, force_law, objective, paths)
    case = case_from_plan(p, pm)
    cache = case.cache()
    done = p.rounded_recession_mm
    if recession_mm is not None:
        done = check_recession_mm(recession_mm, p.muscle, p.cap_mm)
    dose = MuscleDose("patient", pm.side, p.muscle, "recession", p.recession_mm, done,
                      _chord_mm(pm.patient, p.muscle, done), p.cap_mm, p.exceeds_cap)
    rounded = (p.rounded_residual if done == p.rounded_recession_mm
               else _primary_deviation(case, (Operation("patient", p.muscle, "recession", done),),
                                       cache))
    given = "" if recession_mm is None else " (given)"
    description = f"unilateral {p.muscle} recession {done:g} mm{given}"
    advice = p.advice if recession_mm is None else (
        f"{description}: the model predicts {rounded.horizontal_pd:+.2f} PD remaining.")
    return _result("unilateral", description, case, pm, p.pulleys,
                   [_share(case.patient_eye)], [dose], p.residual, rounded, not p.exceeds_cap,
                   p.residual_at_cap, None, [], advice, [ASSUMPTION_TWIN], lateral_deg, cache,
                   t_start)


def plan_bilateral(deviation_pd: float, kind: str = "exo", *, muscle=None, patient=None,
                   fellow_patient=None, share: float | None = None, cap_mm=None,
                   pulleys="active", alpha=DEFAULT_ALPHA, tone=None, solver="proxsuite",
                   lateral_deg: float = DEFAULT_LATERAL_DEG, pathology: str = DEFAULT_PATHOLOGY,
                   force_law: str | None = None,
                   objective: str | None = None,
                   paths: str | None = None) -> ProcedurePlan:
    """Bilateral recession of ``muscle`` (LR for exo, MR for eso); see module docstring.
    ``share``: the patient eye's fraction of the deviation angle (default 0.5, from
    data/clinical_criteria.json); ``fellow_patient``: the fellow eye's own patient file
    (default: the same model)."""
    t_start = time.perf_counter()
    muscle, tone, pd = _common(kind, deviation_pd, muscle, alpha, tone, solver, lateral_deg)
    if share is None:
        share = float(clinical_criteria()["deviation_share"]["bilateral_share"])
    share = number(share, "share (the patient eye's fraction of the deviation)", 0.0, 1.0,
                   lo_open=True, hi_open=True)
    cap = recession_cap_mm(muscle, cap_mm)
    pm = resolve_patient(patient, pulleys, force_law, objective, paths)
    fellow_pm = (pm if fellow_patient is None
                 else resolve_patient(fellow_patient, pulleys, force_law, objective, paths))
    theta = rad_from_pd(pd)
    shares_pd = (100.0 * math.tan(share * theta), 100.0 * math.tan((1.0 - share) * theta))
    kw = dict(alpha=alpha, tone=tone, solver=solver, pathology=pathology)
    eye_p = fit_eye(pm, "patient", kind, muscle, shares_pd[0], **kw)
    if fellow_pm is pm and abs(shares_pd[1] - shares_pd[0]) < 1e-12:
        eye_f = dataclasses.replace(eye_p, role="fellow")  # mirror image: the same numbers
    else:
        eye_f = fit_eye(fellow_pm, "fellow", kind, muscle, shares_pd[1], **kw)
    case = Case(kind, pd, (eye_p, eye_f), float(alpha), tone, solver)
    cache = case.cache()
    other_side = "left" if pm.side == "right" else "right"
    doses, exact_ops, cap_ops = [], [], []
    for e, side in ((eye_p, pm.side), (eye_f, other_side)):
        r, ok, why = _fit_recession_mm(e.pathological(), e.primary_activations, muscle)
        if not ok:
            raise NoSolutionError(
                f"bilateral {muscle} recession: for the {e.role} eye's {e.share_pd:.1f} PD "
                f"share, {why} in this model", status=Status.AT_BOUND, solver="recession", value=e.share_pd)
        rounded = on_grid(r, cap)
        doses.append(MuscleDose(e.role, side, muscle, "recession", r, rounded,
                                _chord_mm(e.healthy, muscle, rounded), cap, r > cap))
        exact_ops.append(Operation(e.role, muscle, "recession", r))
        cap_ops.append(Operation(e.role, muscle, "recession", min(r, cap)))
    within = not any(d.exceeds_cap for d in doses)
    residual = _primary_deviation(case, exact_ops, cache)
    rounded_ops = [Operation(d.eye, d.muscle, d.action, d.rounded_mm) for d in doses]
    rounded_res = _primary_deviation(case, rounded_ops, cache)
    at_caps = None if within else _primary_deviation(case, cap_ops, cache)
    amounts = " / ".join(f"{d.rounded_mm:g}" for d in doses)
    description = f"bilateral {muscle} recession {amounts} mm"
    if within:
        advice = (f"Recess both {muscle} {amounts} mm (0.5 mm grid); the model predicts "
                  f"{rounded_res.horizontal_pd:+.2f} PD remaining.")
    else:
        need = max(d.exact_mm for d in doses)
        advice = (f"Bilateral {muscle} recession needs {need:.1f} mm per eye, beyond the "
                  f"{cap:g} mm cap; at the caps {at_caps.horizontal_pd:+.1f} PD would remain.")
    assumptions = [
        ASSUMPTION_TWIN,
        f"each eye carries its share of the deviation angle ({share:g} / {1 - share:g}: "
        f"{shares_pd[0]:.2f} / {shares_pd[1]:.2f} PD), explained by its own {muscle} force",
        "the fellow eye is " + ("the same patient model (mirror image)" if fellow_patient is None
                                else f"patient file {patient_label(fellow_pm)}")
        + "; the relative deviation is the sum of both eyes' angles",
    ]
    return _result("bilateral", description, case, pm, pulleys,
                   [_share(eye_p), _share(eye_f, other_side)], doses, residual, rounded_res, within,
                   at_caps, None, [], advice, assumptions, lateral_deg, cache, t_start)


def plan_recess_resect(deviation_pd: float, kind: str = "exo", *, muscle=None, patient=None,
                       cap_mm=None, resect_cap_mm=None, criterion: str = "incomitance",
                       pulleys="active", alpha=DEFAULT_ALPHA, tone=None, solver="proxsuite",
                       lateral_deg: float = DEFAULT_LATERAL_DEG,
                       pathology: str = DEFAULT_PATHOLOGY,
                       force_law: str | None = None,
                       objective: str | None = None,
                       paths: str | None = None) -> ProcedurePlan:
    """Recession of ``muscle`` plus resection of its antagonist on the patient's eye, split
    by ``criterion`` (see module docstring)."""
    t_start = time.perf_counter()
    muscle, tone, pd = _common(kind, deviation_pd, muscle, alpha, tone, solver, lateral_deg)
    choice(criterion, "criterion", tuple(CRITERIA))
    antagonist = ANTAGONIST[muscle]
    cap = recession_cap_mm(muscle, cap_mm)
    cap_s = resection_cap_mm(antagonist, resect_cap_mm)
    case = unilateral_case(pd, kind, muscle=muscle, patient=patient, pulleys=pulleys,
                           alpha=alpha, tone=tone, solver=solver, pathology=pathology,
                           force_law=force_law, objective=objective, paths=paths)
    eye = case.patient_eye
    pm = eye.model
    cache = case.cache()
    sick = eye.pathological()
    ant_mask = MUSCLE_MASKS[antagonist]
    positions = lateral_positions(lateral_deg)
    candidates = []
    n = int(math.floor(cap_s / GRID_MM + 1e-9))
    for k in range(1, n + 1):
        s = k * GRID_MM
        r, ok, why = _fit_recession_mm(jit_resected(sick, ant_mask, jnp.asarray(s * MM)),
                                       eye.primary_activations, muscle)
        if ok and r > cap:
            ok, why = False, f"needs {r:.2f} mm {muscle} recession, beyond the {cap:g} mm cap"
        rml = pvl = None
        if ok:
            ops = (Operation("patient", muscle, "recession", r),
                   Operation("patient", antagonist, "resection", s))
            inc = lateral_incomitance(
                gaze_table(version_angles(positions, eyes_in_version(case, ops), cache)),
                pm.side)
            rml, pvl = inc.right_minus_left_pd, inc.primary_vs_lateral_pd
        candidates.append(SplitCandidate(s, r if math.isfinite(r) else None, ok, why, rml, pvl))
    feasible = [c for c in candidates if c.feasible]
    assumptions = [
        ASSUMPTION_TWIN,
        f"resection shortens the {antagonist} muscle-tendon unit: its tendon slack length "
        "drops by the resected length (fibres stretched by it; l_opt and F_max unchanged)",
        f"split chosen on the 0.5 mm resection grid in ({0:g}, {cap_s:g}] mm by "
        + ("least lateral incomitance |H(right) - H(left)|" if criterion == "incomitance"
           else "the closest recession and resection amounts (equal dose)"),
    ]
    if feasible:
        if criterion == "incomitance":
            best = min(feasible, key=lambda c: abs(c.right_minus_left_pd))
        else:
            best = min(feasible, key=lambda c: abs(c.recession_mm - c.resection_mm))
        r, s = best.recession_mm, best.resection_mm
        within = True
    else:
        # No pair within both caps: the largest resection, the recession it would need
        # (beyond the cap), and what the caps leave.
        last = candidates[-1]
        if last.reason.startswith("overcorrects"):
            raise NoSolutionError(
                f"a {last.resection_mm:g} mm {antagonist} resection overcorrects {pd:g} PD on "
                f"its own in this model, and no smaller one on the 0.5 mm grid leaves a "
                f"recession within the {cap:g} mm cap: plan a one-muscle recession instead",
                status=Status.AT_BOUND, solver="resection", value=pd, bound=cap)
        s = last.resection_mm
        r = last.recession_mm if last.recession_mm is not None else cap
        within = False
    r_round = on_grid(r, cap)
    doses = [
        MuscleDose("patient", pm.side, muscle, "recession", r, r_round,
                   _chord_mm(pm.patient, muscle, r_round), cap, r > cap),
        MuscleDose("patient", pm.side, antagonist, "resection", s, s, None, cap_s, False),
    ]
    exact = (Operation("patient", muscle, "recession", r),
             Operation("patient", antagonist, "resection", s))
    rounded_ops = (Operation("patient", muscle, "recession", r_round),
                   Operation("patient", antagonist, "resection", s))
    residual = _primary_deviation(case, exact, cache)
    rounded_res = _primary_deviation(case, rounded_ops, cache)
    at_caps = None
    if not within:
        at_caps = _primary_deviation(case, (Operation("patient", muscle, "recession", cap),
                                            Operation("patient", antagonist, "resection", cap_s)),
                                     cache)
    description = f"{muscle} recession {r_round:g} mm + {antagonist} resection {s:g} mm"
    if within:
        advice = (f"Recess {muscle} {r_round:g} mm and resect {antagonist} {s:g} mm (0.5 mm "
                  f"grid); the model predicts {rounded_res.horizontal_pd:+.2f} PD remaining.")
    else:
        advice = (f"No recess-resect within the caps ({muscle} recession {cap:g} mm, "
                  f"{antagonist} resection {cap_s:g} mm) corrects {pd:g} PD; at the caps "
                  f"{at_caps.horizontal_pd:+.1f} PD would remain.")
    return _result("recess-resect", description, case, pm, pulleys, [_share(eye)], doses,
                   residual, rounded_res, within, at_caps, criterion, candidates, advice,
                   assumptions, lateral_deg, cache, t_start)


def plan_procedure(deviation_pd: float, kind: str = "exo", procedure: str = "unilateral", *,
                   options: ModelOptions | None = None, **plan_kwargs) -> ProcedurePlan:
    """Plan ``procedure`` ("unilateral", "bilateral" or "recess-resect") for a measured
    primary-gaze deviation (PD > 0, kind "exo"/"eso"). ``options``: the model's
    :class:`~pineye.options.ModelOptions` (its fields may also be given as keywords, which
    override it, as in :func:`pineye.surgery.planning.plan`). ``plan_kwargs``: planning.plan's
    own (muscle, patient, cap_mm) plus ``lateral_deg`` (incomitance gaze, default 25 deg)
    and, per procedure: unilateral ``recession_mm``; bilateral ``fellow_patient``,
    ``share``; recess-resect ``resect_cap_mm``, ``criterion``. Keywords of another
    procedure that are None are ignored, others are an error."""
    opts, plan_kwargs = split_options(options, plan_kwargs)
    plan_kwargs = {**plan_kwargs, **model_keywords(opts)}
    choice(kind, "kind ('exo' = exotropia, 'eso' = esotropia)", tuple(KINDS))
    choice(procedure, "procedure", tuple(PROCEDURE_OPTIONS))
    for other, names in PROCEDURE_OPTIONS.items():
        if other == procedure:
            continue
        for name in names:
            if name in plan_kwargs:
                if plan_kwargs[name] is not None:
                    raise InputError(f"{name} does not apply to a {procedure} procedure")
                del plan_kwargs[name]
    fn = {"unilateral": plan_unilateral, "bilateral": plan_bilateral,
          "recess-resect": plan_recess_resect}[procedure]
    return fn(deviation_pd, kind, **{k: v for k, v in plan_kwargs.items() if v is not None})


def two_muscle_alternatives(plan, *, patient=None, **kwargs) -> list[ProcedurePlan]:
    """Bilateral recession and recess-resect for the deviation of a results.Plan (same
    patient, pulleys, alpha, tone, solver; the plan's cap for the recessed muscle).
    Meant for a unilateral plan that exceeds its cap; ``patient`` overrides the plan's
    patient (needed when the plan was made from an in-memory PatientModel)."""
    common = dict(muscle=plan.muscle, patient=plan.patient if patient is None else patient,
                  cap_mm=plan.cap_mm)
    common.update(kwargs)
    return [plan_procedure(plan.deviation_pd, plan.kind, proc, options=plan.options, **common)
            for proc in ("bilateral", "recess-resect")]
