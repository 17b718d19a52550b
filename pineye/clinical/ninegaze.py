r"""Clinical outputs: the nine-gaze table before and after surgery, and the lateral incomitance
report of a plan.

The deviations come from :mod:`pineye.solvers.versions` (Hering's law, the fellow eye as the
patient eye's healthy twin); the cases from :mod:`pineye.surgery.cases`; the incomitance
measure from :mod:`pineye.surgery.incomitance`.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field

from .. import exported
from ..checks import require_finite
from ..records import Record
from ..model.paths import paths_name
from ..model.patient import Patient
from ..errors import InputError, SolverError
from ..solvers.versions import (DEFAULT_LATERAL_DEG, InnervationCache, gaze_table, lateral_positions,
                                nine_gaze_positions, prepare_single_gazes, version_angles)
from ..surgery.cases import Case, case_from_plan, eyes_in_version, patient_label, unilateral_case
from ..surgery.incomitance import Incomitance, IncomitanceReport, incomitance_for, lateral_incomitance
from ..surgery.operations import Operation
from ..options import ModelOptions, split_options
from ..surgery.arguments import resolve_patient
from ..surgery.calibrations import model_keywords
from ..surgery.planner import jit_plan_program
from ..surgery.planning import plan
from ..surgery.results import Plan
from ..surgery.procedures import ProcedurePlan, plan_procedure


@dataclass(frozen=True)
class NineGaze(Record):
    """The nine-gaze table before and after surgery, with lateral incomitance
    (:func:`nine_gaze`). ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes:

    - ``patient``, ``side`` ("right"/"left"), ``kind`` ("exo"/"eso"), ``deviation_pd``: the
      primary deviation planned for (PD); ``procedure``: the surgery, in words;
      ``operations``: the operations of the post-op table (dicts of eye, muscle, action,
      amount_mm); ``fixing_eye``: "fellow" (it fixes each target).
    - ``lateral_deg``, ``vertical_deg``: the gaze angles of the side and the up/down
      positions (deg).
    - ``preop``, ``postop``: the tables, one row per position (a
      :class:`~pineye.solvers.versions.GazeDeviation`: horizontal and vertical in PD, + = exo and
      the patient's eye hyper; torsion in deg, + = excyclo); ``postop`` None without
      operations.
    - ``incomitance_preop``, ``incomitance_postop``: the lateral
      :class:`~pineye.surgery.incomitance.Incomitance` of each table (PD).
    - ``max_innervation_residual_nm``: the largest torque the healthy twin's innervation QP
      leaves at a target (N·m).
    - ``notes``; ``pathology`` and ``pathology_detail``: what explains the deviation, in
      words; ``force_law``, ``objective``, ``paths``: the model's choices.
    - ``postop_band``: the +-1 SD band of the post-op table over drawn eyes (a
      :class:`~pineye.surgery.uncertainty.NineGazeBand` as a dict; PD), None unless asked.
    - ``target_misses``: the published field-of-gaze targets the table misses, one line
      each, with the evidence that would decide it (:func:`field_target_misses`).
    """

    patient: str
    side: str
    kind: str
    deviation_pd: float
    procedure: str
    operations: list[dict]
    fixing_eye: str
    lateral_deg: float
    vertical_deg: float
    preop: tuple
    postop: tuple | None
    incomitance_preop: Incomitance
    incomitance_postop: Incomitance | None
    max_innervation_residual_nm: float
    notes: list[str] = field(default_factory=list)
    pathology: str = ""
    pathology_detail: str = ""
    force_law: str = ""
    objective: str = ""
    postop_band: dict | None = None
    paths: str = ""
    target_misses: list[str] = field(default_factory=list)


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
        detail = (f"comitant (innervational): each eye's horizontal recti receive the "
                  f"command for its gaze {eye.offset_deg:+.2f} deg of abduction, its "
                  "cyclovertical muscles the command for its own position")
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
        operations=[op.to_dict() for op in operations],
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
    result = dataclasses.replace(result, target_misses=field_target_misses(result))
    require_finite(result, "nine-gaze table", SolverError)
    return result


# ----------------------------------------------------------------------------- targets
#
# The published targets of the field of gaze a table is checked against (PD; lateral minus
# primary = the deviation in side gaze minus that in primary gaze, + = more exo):
VERTICAL_PRIMARY_PD = 1.0  # after a horizontal surgery on an eye with no vertical deviation
VERTICAL_ELSEWHERE_PD = 2.0
TORSION_PRIMARY_DEG = 1.0
NO_VERTICAL_PREOP_PD = 0.5  # the pre-op table has no vertical deviation
AV_CHANGE_PD = 5.0  # the horizontal (up - down) difference changed by a horizontal surgery
SIDE_GAZE_PD = 5.0  # lateral minus primary after surgery
RECESSED_LR_ABDUCTION_PD = (-5.0, 2.0)  # in abduction of an eye whose LR was recessed
PARESIS_GROWTH_PD = 10.0  # an LR paresis: the eso grows toward abduction at 25 deg
PARESIS_LATERAL_DEG = 25.0
VERTICAL_EVIDENCE = ("Struck & Daley 2013, Cho & Lee 2014: no vertical deviation after "
                     "horizontal surgery")
VERTICAL_DECIDES = ("what would decide it: the path of a recessed rectus in up and down gaze "
                    "by MRI (where it leaves the globe, its pulley's vertical shift); "
                    "`pineye study comitance` splits it by source")
SIDE_EVIDENCE = "Yoon & Kim 2014, Ismail et al. 2021: no lateral incomitance induced"
SIDE_DECIDES = ("what would decide it: the orbital tissues' stiffness over +-40 deg with the "
                "muscles innervated (the model's cubic orbital term stiffens an eccentric "
                "eye); `pineye study comitance`")
PARESIS_EVIDENCE = "Wong, Tweed & Sharpe 2002: the eso grows in the paretic LR's field"
PARESIS_DECIDES = ("what would decide it: the LR's tension across the field (Collins' 8-12 g "
                   "out of field against ~40 g in field; the model's tonic co-contraction "
                   "compresses that modulation)")


def field_target_misses(ng: NineGaze) -> list[str]:
    """The published field-of-gaze targets the table ``ng`` misses, one line each, naming
    the target, its source and the evidence that would decide it; empty when every
    applicable target is met. Applicable: after a horizontal surgery on an eye with no
    vertical deviation, the vertical (|V| <= 1 PD primary, <= 2 PD elsewhere; torsion <= 1
    deg primary) and A/V (<= 5 PD change) targets; after surgery of a comitant deviation the
    side-gaze target (lateral minus primary within +-5 PD, within [-5, +2] PD in abduction
    of an eye whose LR was recessed); before surgery, an LR paresis's shape at 25 deg (the eso grows toward
    the paretic eye's abduction by >= 10 PD and by at least as much as it falls toward
    adduction; adduction not exo; |V| <= 1 PD in primary)."""
    pre = {r.position: r for r in ng.preop}
    abd, add = ("right", "left") if ng.side == "right" else ("left", "right")
    out = []
    if ng.postop:
        post = {r.position: r for r in ng.postop}
        if max(abs(r.vertical_pd) for r in ng.preop) <= NO_VERTICAL_PREOP_PD:
            worst = max(ng.postop, key=lambda r: abs(r.vertical_pd)
                        / (VERTICAL_PRIMARY_PD if r.position == "primary"
                           else VERTICAL_ELSEWHERE_PD))
            limit = VERTICAL_PRIMARY_PD if worst.position == "primary" else VERTICAL_ELSEWHERE_PD
            if abs(worst.vertical_pd) > limit:
                out.append(f"target missed: vertical {worst.vertical_pd:+.2f} PD in "
                           f"{worst.position} gaze after a horizontal surgery (target |V| <= "
                           f"{VERTICAL_PRIMARY_PD:g} PD primary, <= {VERTICAL_ELSEWHERE_PD:g} "
                           f"elsewhere; {VERTICAL_EVIDENCE}); {VERTICAL_DECIDES}")
            t = post["primary"].torsion_deg
            if abs(t) > TORSION_PRIMARY_DEG:
                out.append(f"target missed: torsion {t:+.2f} deg in primary gaze after a "
                           f"horizontal surgery (target <= {TORSION_PRIMARY_DEG:g} deg; "
                           f"{VERTICAL_EVIDENCE}); {VERTICAL_DECIDES}")
            av = ((post["up"].horizontal_pd - post["down"].horizontal_pd)
                  - (pre["up"].horizontal_pd - pre["down"].horizontal_pd))
            if abs(av) > AV_CHANGE_PD:
                out.append(f"target missed: the up minus down difference changed by {av:+.2f}"
                           f" PD (target <= {AV_CHANGE_PD:g}; Lee et al. 2017: sub-A and sub-V"
                           f" patterns fall to ~1 PD); {VERTICAL_DECIDES}")
        recessed_lr = {op.get("eye") for op in ng.operations
                       if op.get("muscle") == "LR" and op.get("action") == "recession"}
        # the side-gaze data are of comitant strabismus (a palsy stays incomitant)
        side_gazes = ((abd, "patient"), (add, "fellow")) if ng.pathology == "comitant" else ()
        for gaze, eye_role in side_gazes:
            drift = post[gaze].horizontal_pd - post["primary"].horizontal_pd
            if eye_role in recessed_lr:
                lo, hi = RECESSED_LR_ABDUCTION_PD
                if not lo <= drift <= hi:
                    who = "the charted" if eye_role == "patient" else "the fellow"
                    out.append(f"target missed: {gaze} gaze minus primary {drift:+.2f} PD, in "
                               f"abduction of {who} eye whose LR was recessed (target "
                               f"[{lo:g}, {hi:+g}] PD: at least the primary correction; "
                               f"{SIDE_EVIDENCE}); {SIDE_DECIDES}")
                    continue
            if abs(drift) > SIDE_GAZE_PD:
                out.append(f"target missed: {gaze} gaze minus primary {drift:+.2f} PD after "
                           f"surgery (target within +-{SIDE_GAZE_PD:g} PD; {SIDE_EVIDENCE}); "
                           f"{SIDE_DECIDES}")
    if ng.pathology == "paretic" and ng.kind == "eso":
        grow = pre["primary"].horizontal_pd - pre[abd].horizontal_pd
        fall = pre[add].horizontal_pd - pre["primary"].horizontal_pd
        at_25 = abs(ng.lateral_deg - PARESIS_LATERAL_DEG) < 1e-9  # the growth's datum
        if at_25 and (grow < PARESIS_GROWTH_PD or grow < fall):
            out.append(f"target missed: the paresis's eso grows {grow:+.2f} PD toward "
                       f"abduction and falls {fall:+.2f} PD toward adduction at "
                       f"{PARESIS_LATERAL_DEG:g} deg (target: grows >= {PARESIS_GROWTH_PD:g} "
                       f"PD and by at least the fall; {PARESIS_EVIDENCE}); {PARESIS_DECIDES}")
        if pre[add].horizontal_pd > 0.0:
            out.append(f"target missed: the paresis is exo in adduction "
                       f"({pre[add].horizontal_pd:+.2f} PD; {PARESIS_EVIDENCE})")
        if abs(pre["primary"].vertical_pd) > VERTICAL_PRIMARY_PD:
            out.append(f"target missed: the paresis's vertical deviation "
                       f"{pre['primary'].vertical_pd:+.2f} PD in primary gaze (target <= "
                       f"{VERTICAL_PRIMARY_PD:g}; Wong, Tweed & Sharpe 2002: 0.3 +- 0.8 PD): "
                       "a strength pathology keeps the whole command of the gaze, the "
                       "cyclovertical share of primary gaze on an adducted eye; the comitant "
                       "command's own-position share removes it there (`pineye study "
                       "comitance`)")
    return out


def nine_gaze(deviation_pd: float, kind: str = "exo", *, procedure: str = "unilateral",
              recession_mm: float | None = None, lateral_deg: float = DEFAULT_LATERAL_DEG,
              vertical_deg: float | None = None, muscle: str | None = None, patient=None,
              cap_mm: float | None = None, uncertainty: bool = False, draws: int = 1000,
              seed: int = 0, options: ModelOptions | None = None,
              **keywords) -> NineGaze:
    """The nine-gaze table for a deviation, before and after a planned procedure.

    procedure: "unilateral" (one-muscle recession; ``recession_mm`` overrides the planned
    amount, default: the plan's recession on the 0.5 mm grid), "bilateral" or
    "recess-resect" (see :mod:`pineye.procedures`), or "none" (pre-operative only).
    uncertainty: add the post-operative table's +-1 SD band over ``draws`` drawn eyes
    (``seed``; :func:`pineye.surgery.uncertainty.nine_gaze_band`, the draws of
    ``pineye plan --uncertainty``), for the doses of the table. ``options``: the model's
    :class:`~pineye.options.ModelOptions`; its fields (pulleys, pathology, force_law,
    objective, paths, tone, calibration, alpha, solver) may also be given as keywords,
    which override it. The other ``keywords`` are the procedure's (fellow_patient, share,
    resect_cap_mm, criterion: :func:`pineye.surgery.procedures.plan_procedure`).
    """
    nine_gaze_positions(lateral_deg, vertical_deg)  # the table's own arguments, first
    opts, procedure_kwargs = split_options(options, keywords)
    model = model_keywords(opts)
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
        case = unilateral_case(deviation_pd, kind, muscle=muscle, patient=patient, **model)
        return nine_gaze_for(case, (), procedure="none", lateral_deg=lateral_deg,
                             vertical_deg=vertical_deg)
    result = plan_procedure(deviation_pd, kind, procedure, recession_mm=recession_mm,
                            muscle=muscle, patient=patient, cap_mm=cap_mm,
                            lateral_deg=lateral_deg, options=opts, **procedure_kwargs)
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
        lateral_deg=lateral_deg, vertical_deg=vertical_deg, **model_keywords(opts, solver=False))
    return dataclasses.replace(table, postop_band=band.to_dict())


# ----------------------------------------------------------------------------- reports


def _plan_arguments(params: dict, patient) -> dict:
    """The dict of :func:`pineye.surgery.planning.plan` arguments given to incomitance_report,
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


class IncomitanceAhead:
    """The lateral incomitance's programs compiling in a daemon thread
    (:func:`incomitance_ahead`); :meth:`finish` before the report, and before the process
    ends."""

    def __init__(self, patient: Patient | None, after: str):
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(patient, after), daemon=True,
                                        name="pineye-incomitance-ahead")
        self._thread.start()

    def _run(self, patient, after):
        try:
            while patient is not None and not self._cancel.is_set():  # once the plan is traced
                if exported.wait_traced(after, timeout_s=0.05):
                    prepare_single_gazes(patient)
                    return
        except Exception:  # noqa: BLE001 (speed only: the report compiles what it needs)
            pass

    def finish(self) -> None:
        """End the thread's wait for the plan program and wait for the compilations it
        already started."""
        self._cancel.set()
        self._thread.join()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()


def incomitance_ahead(patient=None, options: ModelOptions | None = None) -> IncomitanceAhead:
    """Compile, in a daemon thread, the programs the lateral incomitance of a plan of
    ``patient`` (None, a path or a PatientModel) under model ``options`` runs
    (:func:`pineye.solvers.versions.prepare_single_gazes`), starting when this process has
    traced the plan program (:func:`pineye.exported.wait_traced`): XLA then compiles the
    plan on one core, mostly without Python's interpreter lock, and the thread's programs on
    the other (started at once, the two tracings slowed each other: 3.5 s and 1.6 s instead
    of 1.9 s and 0.4 s). Measured alone (2-core machine): the plan program and the
    incomitance's own-position program compile in 8.8 / 9.6 s one after the other and in
    6.7 / 7.7 s together. The patient is resolved in the caller's thread (an error there is
    the plan's to report: the thread then does nothing); an error in the thread costs only
    speed. Call :meth:`IncomitanceAhead.finish` when the command is done."""
    o = options if options is not None else ModelOptions()
    try:
        pm = resolve_patient(patient, o.pulleys, o.force_law, o.objective, o.paths)
    except Exception:  # noqa: BLE001 (the plan reports it with its own message)
        pm = None
    return IncomitanceAhead(None if pm is None else pm.patient, jit_plan_program.name)


def incomitance_report(plan_or_params, *, lateral_deg: float = DEFAULT_LATERAL_DEG,
                       patient=None) -> IncomitanceReport:
    """Lateral incomitance of a plan, before and after its surgery.

    ``plan_or_params``: a :class:`pineye.surgery.results.Plan` (its fitted force ratio and its
    recession on the 0.5 mm grid are used: no refit), a
    :class:`pineye.procedures.ProcedurePlan`, or a dict of :func:`pineye.surgery.planning.plan`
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
