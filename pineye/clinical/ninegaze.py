r"""Clinical outputs: the nine-gaze table before and after surgery, and the lateral incomitance
report of a plan.

The deviations come from :mod:`pineye.solvers.versions` (Hering's law, the fellow eye as the
patient eye's healthy twin); the cases from :mod:`pineye.surgery.cases`; the incomitance
measure from :mod:`pineye.surgery.incomitance`.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from ..checks import require_finite
from ..model.paths import paths_name
from ..errors import InputError, SolverError
from ..solvers.activation import DEFAULT_ALPHA
from ..solvers.versions import (DEFAULT_LATERAL_DEG, InnervationCache, gaze_table, lateral_positions,
                                nine_gaze_positions, version_angles)
from ..surgery.cases import Case, case_from_plan, eyes_in_version, patient_label, unilateral_case
from ..surgery.incomitance import Incomitance, IncomitanceReport, incomitance_for, lateral_incomitance
from ..surgery.operations import Operation
from ..surgery.planning import Plan, plan
from ..surgery.procedures import ProcedurePlan, plan_procedure


@dataclass(frozen=True)
class NineGaze:
    """The nine-gaze table before and after surgery, with lateral incomitance."""

    patient: str
    side: str
    kind: str
    deviation_pd: float
    procedure: str
    operations: list
    fixing_eye: str
    lateral_deg: float
    vertical_deg: float
    preop: tuple
    postop: tuple | None
    incomitance_preop: Incomitance
    incomitance_postop: Incomitance | None
    max_innervation_residual_nm: float
    notes: list = field(default_factory=list)
    pathology: str = ""  # what explains the deviation (pineye.surgery.pathology)
    pathology_detail: str = ""
    force_law: str = ""
    objective: str = ""  # the activation objective (pineye.model.objective)
    # +-1 SD band of the post-operative table over drawn eyes (uncertainty.NineGazeBand as
    # a dict; ``uncertainty=True``), None otherwise
    postop_band: dict | None = None
    paths: str = ""  # the muscle paths (pineye.model.paths)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)


FIXING_EYE_NOTE = ("the fellow eye fixes each target; the table is the deviation of the "
                   "patient's eye (Hering's law, fellow eye = the patient eye's healthy twin)")


def nine_gaze_for(case: Case, operations=(), *, procedure: str = "none",
                  lateral_deg: float = DEFAULT_LATERAL_DEG, vertical_deg: float | None = None,
                  cache: InnervationCache | None = None) -> NineGaze:
    """Nine-gaze tables of a case before and (if ``operations``) after surgery."""
    positions = nine_gaze_positions(lateral_deg, vertical_deg)
    cache = case.cache() if cache is None else cache
    pre = version_angles(positions, eyes_in_version(case), cache)
    pre_table = gaze_table(pre)
    post_table, post_inc, residual = None, None, pre.max_innervation_residual_nm
    side = case.patient_eye.model.side
    if operations:
        post = version_angles(positions, eyes_in_version(case, operations), cache)
        post_table = gaze_table(post)
        post_inc = lateral_incomitance(post_table, side)
        residual = max(residual, post.max_innervation_residual_nm)
    pm = case.patient_eye.model
    notes = [FIXING_EYE_NOTE]
    if residual > 1e-6:
        notes.append(f"the healthy twin's innervation leaves up to {residual:.1e} N·m of "
                     "torque at a target (QP at its activation bounds)")
    if len(case.eyes) > 1:
        notes.append("both eyes carry a share of the deviation; the table is the relative "
                     "deviation between the visual axes (horizontal and torsional angles add)")
    eye = case.patient_eye
    if eye.pathology == "comitant":
        detail = (f"comitant (innervational): each eye receives the command for its gaze "
                  f"{eye.offset_deg:+.2f} deg of abduction")
    else:
        detail = (f"{eye.pathology}: {eye.pathology_muscle or eye.muscle} maximal force "
                  f"x{eye.force_ratio:.3f}")
    result = NineGaze(
        pathology=eye.pathology,
        pathology_detail=detail,
        force_law=eye.model.patient.law.name,
        objective=eye.model.patient.objective.name,
        paths=paths_name(eye.model.patient),
        patient=patient_label(pm),
        side=pm.side,
        kind=case.kind,
        deviation_pd=case.deviation_pd,
        procedure=procedure,
        operations=[dataclasses.asdict(op) for op in operations],
        fixing_eye="fellow",
        lateral_deg=float(positions[1].horizontal_deg),
        vertical_deg=float(positions[3].vertical_deg),
        preop=pre_table,
        postop=post_table,
        incomitance_preop=lateral_incomitance(pre_table, side),
        incomitance_postop=post_inc,
        max_innervation_residual_nm=residual,
        notes=notes,
    )
    require_finite(result.to_dict(), "nine-gaze table", SolverError)
    return result


def nine_gaze(deviation_pd: float, kind: str = "exo", *, procedure: str = "unilateral",
              recession_mm: float | None = None, lateral_deg: float = DEFAULT_LATERAL_DEG,
              vertical_deg: float | None = None, muscle: str | None = None, patient=None,
              cap_mm: float | None = None, pulleys: str = "active",
              alpha: float = DEFAULT_ALPHA, tone: float | None = None,
              solver: str = "proxsuite", pathology: str = "comitant",
              force_law: str | None = None, objective: str | None = None,
              paths: str | None = None,
              uncertainty: bool = False, draws: int = 1000, seed: int = 0,
              **procedure_kwargs) -> NineGaze:
    """The nine-gaze table for a deviation, before and after a planned procedure.

    procedure: "unilateral" (one-muscle recession; ``recession_mm`` overrides the planned
    amount, default: the plan's recession on the 0.5 mm grid), "bilateral" or
    "recess-resect" (see :mod:`pineye.procedures`), or "none" (pre-operative only).
    uncertainty: add the post-operative table's +-1 SD band over ``draws`` drawn eyes
    (``seed``; :func:`pineye.surgery.uncertainty.nine_gaze_band`, the draws of
    ``pineye plan --uncertainty``), for the doses of the table.
    """
    nine_gaze_positions(lateral_deg, vertical_deg)  # the table's own arguments, first
    from ..checks import choice

    choice(procedure, "procedure", ("unilateral", "bilateral", "recess-resect", "none"))
    if uncertainty:
        from ..surgery.uncertainty import check_draws

        check_draws(draws, seed)
        if procedure == "none":
            raise InputError("the uncertainty band is of the post-operative table: give a "
                             "procedure other than 'none'")
        if procedure == "bilateral" and any(procedure_kwargs.get(k) is not None
                                            for k in ("fellow_patient", "share")):
            raise InputError("the uncertainty band of a bilateral recession draws both eyes "
                             "alike (half the deviation angle each, the fellow the mirror "
                             "image): drop share and fellow_patient")
    if procedure == "none" and (recession_mm is not None or procedure_kwargs):
        given = (["recession_mm"] if recession_mm is not None else []) + sorted(procedure_kwargs)
        raise InputError(f"procedure 'none' charts the pre-operative field only: "
                         f"{', '.join(given)} would be ignored; give a procedure or drop them")
    if procedure == "none":
        case = unilateral_case(deviation_pd, kind, muscle=muscle, patient=patient,
                               pulleys=pulleys, alpha=alpha, tone=tone, solver=solver,
                               pathology=pathology, force_law=force_law, objective=objective,
                               paths=paths)
        return nine_gaze_for(case, (), procedure="none", lateral_deg=lateral_deg,
                             vertical_deg=vertical_deg)
    result = plan_procedure(deviation_pd, kind, procedure, recession_mm=recession_mm,
                            muscle=muscle, patient=patient, cap_mm=cap_mm, pulleys=pulleys,
                            alpha=alpha, tone=tone, solver=solver, lateral_deg=lateral_deg,
                            pathology=pathology, force_law=force_law,
                            objective=objective, paths=paths, **procedure_kwargs)
    ops = result.operations_performed()
    table = nine_gaze_for(result.case, ops, procedure=result.description,
                          lateral_deg=lateral_deg, vertical_deg=vertical_deg)
    if not uncertainty:
        return table
    from ..surgery.uncertainty import nine_gaze_band

    mine = [op for op in ops if op.eye == "patient"]
    band = nine_gaze_band(
        deviation_pd, kind, procedure=procedure, patient=patient, draws=draws, seed=seed,
        recession_mm=sum(op.amount_mm for op in mine if op.action == "recession"),
        resection_mm=sum(op.amount_mm for op in mine if op.action == "resection"),
        lateral_deg=lateral_deg, vertical_deg=vertical_deg, pulleys=pulleys, alpha=alpha,
        tone=tone, pathology=pathology, force_law=force_law, objective=objective,
        paths=paths)
    return dataclasses.replace(table, postop_band=band.to_dict())


# ----------------------------------------------------------------------------- reports


def _plan_arguments(params: dict, patient) -> dict:
    """The dict of :func:`pineye.planning.plan` arguments given to incomitance_report,
    checked against plan()'s signature (an unknown, missing or repeated one is named as the
    dict's, not as plan()'s)."""
    import inspect

    params = dict(params)
    if patient is not None:
        if "patient" in params:
            raise InputError("incomitance_report: patient given twice (in the dict of plan "
                             "arguments and as patient=)")
        params["patient"] = patient
    bad = [k for k in params if not isinstance(k, str)]
    if bad:
        raise InputError(f"incomitance_report: the plan arguments' keys must be names, got "
                         f"{bad[0]!r}")
    from ..options import FIELDS

    sig = inspect.signature(plan)
    named = [n for n, p in sig.parameters.items() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    known = ", ".join(named + list(FIELDS))  # plan()'s own arguments, then its options
    try:
        sig.bind(**params)
        unknown = [k for k in params if k not in named and k not in FIELDS]
        if unknown:
            raise TypeError(f"got an unexpected keyword argument {unknown[0]!r}")
    except TypeError as exc:
        raise InputError(f"incomitance_report: the dict of plan arguments does not fit plan() "
                         f"({exc}); plan() takes {known}") from None
    return params


def incomitance_report(plan_or_params, *, lateral_deg: float = DEFAULT_LATERAL_DEG,
                       patient=None) -> IncomitanceReport:
    """Lateral incomitance of a plan, before and after its surgery.

    ``plan_or_params``: a :class:`pineye.planning.Plan` (its fitted force ratio and its
    recession on the 0.5 mm grid are used: no refit), a
    :class:`pineye.procedures.ProcedurePlan`, or a dict of :func:`pineye.planning.plan`
    arguments (``deviation_pd``, ``kind``, ...), which is planned first.
    """
    nine_gaze_positions(lateral_deg, None)  # the report's own argument, first
    if isinstance(plan_or_params, dict):
        plan_or_params = plan(**_plan_arguments(plan_or_params, patient))
    if isinstance(plan_or_params, ProcedurePlan):
        return incomitance_for(plan_or_params.case, plan_or_params.operations_performed(),
                               plan_or_params.description, lateral_deg)
    if isinstance(plan_or_params, Plan):
        p = plan_or_params
        case = case_from_plan(p, patient)
        ops = (Operation("patient", p.muscle, "recession", float(p.rounded_recession_mm)),)
        return incomitance_for(case, ops, f"{p.muscle} recession {p.rounded_recession_mm:g} mm",
                               lateral_deg)
    raise InputError(
        f"incomitance_report needs a Plan, a ProcedurePlan or a dict of plan() arguments, got "
        f"{type(plan_or_params).__name__}"
    )
