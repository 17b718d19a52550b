"""The web page's one door into pineye: form values in, the CLI's text and JSON out.

Every call the web app makes into the library goes through this module, so that a move of
the library's modules only needs the imports here fixed. The form is read by the CLI's own
argparse parsers (``pineye plan`` and ``pineye patient``), so a bad value gets the message the
command line gives for it; the plan is the one ``pineye plan`` computes and its text and
``--json`` are the CLI's formatting. Figures use matplotlib's ``Figure`` API (no pyplot, no
backend switch) and are returned as bytes: nothing is written to disk.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import math
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import PurePath

import numpy as np

# --- the library (today's module layout; issue 10 moves these: fix the imports here only)
from ..checks import require_finite
from ..records import to_json_text
from ..cli import clinical as _cli_clinical
from ..cli import decide as _cli_decide
from ..cli import run as _cli
from ..clinical import hess as _hess
from ..clinical import ninegaze as _clinical
from ..clinical.reports import format_procedure_plan
from ..errors import InputError, NoSolutionError
from ..model import variants as _variants
from ..model.patient import load_patient_text, to_urdf
from ..solvers.versions import DEFAULT_LATERAL_DEG as _DEFAULT_LATERAL_DEG
from ..surgery import arguments as _arguments, planning as _planning, stepwise as _stepwise
from ..surgery import procedures as _procedures
from ..surgery.cases import case_from_plan, patient_label
from ..surgery.operations import Operation
from ..surgery.recession import RECESSION_SEARCH_RANGE_M
from ..units import MM

# What the command line answers with exit 2 or 3 (its one-line message) is shown on the form.
USER_ERRORS = (InputError, NoSolutionError, OSError)

MAX_UPLOAD_BYTES = 1024 * 1024  # a patient URDF is ~10 kB
PROCEDURES = _cli_clinical.PROCEDURE_CHOICES
DEFAULT_LATERAL_DEG = _DEFAULT_LATERAL_DEG
# The nine positions as the chart is drawn (patient's right on the right).
CHART_ROWS = (("up-left", "up", "up-right"), ("left", "primary", "right"),
              ("down-left", "down", "down-right"))
POSITIONS = tuple(p for row in CHART_ROWS for p in row)
DOSE_POINTS = 24  # recessions on the dose-response curve (a multiple of 3: the plan's batch)

NINE_FIT_NOTICE = (
    "Fitting the model to a nine-position measurement is not implemented yet: the plan uses "
    "the primary-position deviation only. The measured table is shown beside the model's "
    "pre-operative table for comparison; it does not change the plan.")
UNCERTAINTY_NOTICE = ("Probability of success per option: tick it on the form (one-muscle "
                      "plans; the first such page after start compiles for about a minute).")
UNCERTAINTY_TWO_MUSCLE = ("Probability of success per option of a bilateral recession draws "
                          "both eyes alike (half the deviation each): leave the share empty.")
UNCERTAINTY_DRAWS = 1000  # the command line's default (pineye plan --uncertainty)

# Form field <- CLI flag, to put a CLI message next to the field it is about.
FLAG_FIELDS = {"--deviation": "deviation", "--exo": "direction", "--eso": "direction",
               "--cap": "cap", "--procedure": "procedure", "--share": "share",
               "--resect-cap": "resect_cap", "--criterion": "criterion",
               "--refraction": "refraction",
               "--axial-length": "axial_length", "--side": "eye",
               "--pathology": "pathology", "--force-law": "force_law",
               "--objective": "objective", "--paths": "paths"}
# The model choices of `pineye plan` on the form: field <- the plan parser's destination.
MODEL_FIELDS = ("pathology", "force_law", "objective", "paths")
# Library messages start with what they are about.
MESSAGE_FIELDS = (("deviation", "deviation"), ("a ", "deviation"), ("kind", "direction"),
                  ("cap", "cap"), ("resection cap", "resect_cap"), ("no default", "resect_cap"),
                  ("share", "share"), ("the patient eye's share", "share"), ("criterion", "criterion"), ("procedure", "procedure"),
                  ("refraction", "refraction"),
                  ("axial", "axial_length"), ("side", "eye"), ("patient file", "patient_file"),
                  ("generated patient", "refraction"))

_LOCK = threading.Lock()  # one computation at a time: a single-user clinic tool


class InputProblem(Exception):
    """Refused input: ``message`` is what the CLI says, ``field`` the form field it is about
    ('' when it is about the whole request)."""

    def __init__(self, message: str, field: str = ""):
        super().__init__(message)
        self.message = message
        self.field = field


def _field_for_message(message: str, default: str = "") -> str:
    for prefix, name in MESSAGE_FIELDS:
        if message.startswith(prefix):
            return name
    return default


# ----------------------------------------------------------------------------- the CLI's parsers


class _Refused(Exception):
    pass


def _raise(message):
    raise _Refused(message)


@lru_cache(maxsize=None)
def _cli_parser(command: str) -> argparse.ArgumentParser:
    """The CLI's own sub-parser for ``command``, made to raise instead of exiting."""
    parser = _cli.build_parser()
    for action in parser._actions:  # the sub-command table
        if isinstance(action, argparse._SubParsersAction):
            sub = action.choices[command]
            sub.exit_on_error = False
            sub.error = _raise
            return sub
    raise RuntimeError(f"pineye's CLI has no {command!r} command")


def model_choices() -> dict:
    """{form field: (choices, default, help)} of the model choices, as ``pineye plan`` takes
    them (a default of None: the patient model's own; help: the flag's help text)."""
    actions = {a.dest: a for a in _cli_parser("plan")._actions}
    return {name: (tuple(actions[name].choices), actions[name].default, actions[name].help)
            for name in MODEL_FIELDS}


def _parse_cli(command: str, argv: list[str]) -> argparse.Namespace:
    try:
        args = _cli_parser(command).parse_args(argv)
    except argparse.ArgumentError as exc:
        raise InputProblem(str(exc), FLAG_FIELDS.get(exc.argument_name or "", "")) from None
    except _Refused as exc:
        msg = str(exc)
        where = next((f for flag, f in FLAG_FIELDS.items() if flag in msg), "")
        raise InputProblem(msg, where) from None
    try:  # the command line's own check of its shared flags, with its message
        _cli.check_flags(args)
    except InputError as exc:
        msg = str(exc)
        where = next((f for flag, f in FLAG_FIELDS.items() if msg.startswith(flag)), "")
        raise InputProblem(msg, where) from None
    return args


# ----------------------------------------------------------------------------- the request


@dataclass
class PlanRequest:
    """A plan request as read from the form (values the CLI's parsers accepted)."""

    eye: str
    kind: str
    deviation_pd: float
    procedure: str
    cap_mm: float | None
    share: float | None
    resect_cap_mm: float | None
    criterion: str | None
    refraction_d: float | None
    axial_length_mm: float | None
    patient_text: str | None = None
    patient_filename: str | None = None
    measured: dict | None = None  # nine-position table, horizontal PD (+ exo)
    deviation_from_table: bool = False
    uncertainty: bool = False  # dose under uncertainty (pineye plan --uncertainty)
    # the model (pineye plan --pathology/--force-law/--objective/--paths; None: the model's)
    pathology: str = "comitant"
    force_law: str | None = None
    objective: str | None = None
    paths: str | None = None

    def model_kwargs(self) -> dict:
        """The model-choice keywords of planning.plan, plan_procedure and dose_uncertainty."""
        return dict(pathology=self.pathology, force_law=self.force_law,
                    objective=self.objective, paths=self.paths)

    def model_options(self):
        """The model choices as one validated :class:`pineye.options.ModelOptions`."""
        from ..options import ModelOptions

        return ModelOptions(**self.model_kwargs())


def _text(form, name: str) -> str:
    value = form.get(name)
    return "" if value is None else str(value).strip()


def _measured_table(form) -> dict | None:
    """The nine-position measurement (horizontal PD, + = exo, - = eso), or None if empty."""
    raw = {p: _text(form, f"m_{p}") for p in POSITIONS}
    if not any(raw.values()):
        return None
    out = {}
    for p, v in raw.items():
        if not v:
            continue
        try:
            x = float(v)
        except ValueError:
            raise InputProblem(f"nine-position table, {p}: invalid float value: {v!r}",
                               f"m_{p}") from None
        if not math.isfinite(x):
            raise InputProblem(f"nine-position table, {p}: must be a finite number, got {x}",
                               f"m_{p}")
        if abs(x) > _arguments.MAX_DEVIATION_PD:
            raise InputProblem(f"nine-position table, {p}: {x:g} PD is beyond "
                               f"{_arguments.MAX_DEVIATION_PD:g} PD", f"m_{p}")
        out[p] = x
    return out


def read_form(form, upload: tuple[str, bytes] | None = None) -> PlanRequest:
    """Read the form's fields (a mapping of str) and the optional uploaded patient file
    ((filename, bytes)); raise InputProblem with the CLI's message for a bad value."""
    eye = _text(form, "eye") or "right"
    direction = _text(form, "direction")
    deviation = _text(form, "deviation")
    procedure = _text(form, "procedure") or "unilateral"
    cap = _text(form, "cap")
    refraction = _text(form, "refraction")
    axial = _text(form, "axial_length")

    measured = _measured_table(form)
    from_table = False
    if not deviation and measured is not None and "primary" in measured:
        primary = measured["primary"]
        if primary == 0:
            raise InputProblem("nine-position table, primary: 0 PD is no deviation to plan for",
                               "m_primary")
        table_kind = "exo" if primary > 0 else "eso"
        if direction and direction != table_kind:
            raise InputProblem(
                f"nine-position table, primary: {primary:+g} PD is an "
                f"{'exo' if primary > 0 else 'eso'}deviation (+ exo, - eso) but the direction "
                f"given is {direction}", "m_primary")
        direction, deviation, from_table = table_kind, repr(abs(primary)), True

    argv = ["--procedure=" + procedure]
    if deviation:
        argv.append("--deviation=" + deviation)
    if direction in ("exo", "eso"):
        argv.append("--" + direction)
    if cap:
        argv.append("--cap=" + cap)
    two_muscle = {"share": "--share", "resect_cap": "--resect-cap", "criterion": "--criterion"}
    for name, flag in two_muscle.items():
        if _text(form, name):
            argv.append(f"{flag}={_text(form, name)}")
    for name in MODEL_FIELDS:
        if _text(form, name):
            argv.append(f"--{name.replace('_', '-')}={_text(form, name)}")
    if direction and direction not in ("exo", "eso"):
        # not a CLI flag: the library's own message for a bad kind
        _planning_message(lambda: _arguments.check_pathology_input(1.0, direction, None))
    args = _parse_cli("plan", argv)
    try:  # the command line's check that a deviation is given, with its message
        _cli_decide.prepare(args)
    except InputError as exc:
        raise InputProblem(str(exc), "deviation") from None
    # cli_clinical.plan_command's check, with its message
    own = {"unilateral": (), "bilateral": ("--share",),
           "recess-resect": ("--resect-cap", "--criterion")}[args.procedure]
    for name, flag in two_muscle.items():
        if _text(form, name) and flag not in own:
            raise InputProblem(f"{flag} does not apply to --procedure {args.procedure}", name)

    pargv = ["--out=-", "--side=" + eye]  # --out is never used: nothing is written
    if refraction:
        pargv.append("--refraction=" + refraction)
    if axial:
        pargv.append("--axial-length=" + axial)
    pargs = _parse_cli("patient", pargv)

    text = name = None
    if upload is not None and upload[1]:
        name = PurePath(upload[0] or "upload.urdf").name[:120] or "upload.urdf"
        if len(upload[1]) > MAX_UPLOAD_BYTES:
            raise InputProblem(f"patient file {name} is larger than "
                               f"{MAX_UPLOAD_BYTES // 1024} kB", "patient_file")
        if refraction or axial:
            raise InputProblem("give the patient as a file or as a refraction / axial length, "
                               "not both", "patient_file")
        try:
            text = upload[1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputProblem(f"patient file {name} cannot be read: {exc}",
                               "patient_file") from None
    return PlanRequest(eye=pargs.side, kind=args.kind, deviation_pd=args.deviation,
                       procedure=args.procedure, cap_mm=args.cap, share=args.share,
                       resect_cap_mm=args.resect_cap, criterion=args.criterion,
                       refraction_d=pargs.refraction if refraction else None,
                       axial_length_mm=pargs.axial_length, patient_text=text,
                       patient_filename=name, measured=measured,
                       deviation_from_table=from_table,
                       uncertainty=_text(form, "uncertainty") in ("on", "1", "true", "yes"),
                       pathology=args.pathology, force_law=args.force_law,
                       objective=args.objective, paths=args.paths)


def _planning_message(fn):
    try:
        return fn()
    except USER_ERRORS as exc:
        raise InputProblem(str(exc), _field_for_message(str(exc))) from None


# ----------------------------------------------------------------------------- patients


@lru_cache(maxsize=16)
def _generated_patient(refraction_d: float, axial_length_mm: float | None, side: str):
    spec = _variants.generate_patient(refraction_d, axial_length_mm=axial_length_mm, side=side)
    return load_patient_text(to_urdf(spec), where=f"generated patient {spec.name!r}")


@lru_cache(maxsize=8)
def _uploaded_patient(digest: str, text: str, name: str):
    return load_patient_text(text, where=f"patient file {name}")


def request_patient(req: PlanRequest):
    """The PatientModel of a request: the uploaded file, an eye generated from refraction or
    axial length (in memory), or the bundled emmetropic eye (through
    :func:`pineye.surgery.arguments.resolve_patient`, the one loader of a patient argument,
    as the command line's default). The form's fields are turned into a patient here; the
    patient is loaded and its model choices applied there. Nothing is written to disk."""
    if req.patient_text is not None:
        digest = hashlib.sha256(req.patient_text.encode()).hexdigest()
        try:
            pm = _uploaded_patient(digest, req.patient_text, req.patient_filename)
        except USER_ERRORS as exc:
            raise InputProblem(str(exc), "patient_file") from None
        if pm.side != req.eye:
            raise InputProblem(f"patient file {req.patient_filename} describes a {pm.side} eye; "
                               f"the form says {req.eye}", "eye")
        return pm
    refraction = req.refraction_d or 0.0
    if refraction == 0.0 and req.axial_length_mm is None and req.eye == "right":
        return _arguments.resolve_patient(None)  # the bundled file, as the CLI's default
    try:
        return _generated_patient(refraction + 0.0, req.axial_length_mm, req.eye)
    except USER_ERRORS as exc:
        where = "axial_length" if req.axial_length_mm is not None else "refraction"
        raise InputProblem(str(exc), where) from None


# ----------------------------------------------------------------------------- the result


@dataclass
class DoseResponse:
    muscle: str
    side: str
    recessions_mm: list
    horizontal_pd: list
    planned_mm: float | None
    exact_mm: float | None
    cap_mm: float
    caption: str


@dataclass
class PlanResult:
    request: PlanRequest
    patient: str
    side: str
    plan_text: str  # what `pineye plan` prints
    plan_json: dict  # what `pineye plan --json` prints
    dose_lines: list  # (label, rounded mm, exact mm, cap mm, exceeds) per operated muscle
    residual_pd: float  # at the grid doses
    advice: str
    incomitance: str
    ninegaze: object  # clinical.NineGaze (None for the plan alone)
    ninegaze_text: str  # what `pineye ninegaze` prints
    hess: object  # hess.HessChart (None for the plan alone)
    dose_response: DoseResponse | None
    notes: list = field(default_factory=list)
    uncertainty: object = None  # a DoseUncertainty, when asked for
    timings_ms: dict = field(default_factory=dict)


def _plan_unilateral(req: PlanRequest, pm):
    """`pineye plan` (cli_clinical.plan_command) with the patient model passed through."""
    p = _planning.plan(req.deviation_pd, req.kind, patient=pm, cap_mm=req.cap_mm,
                       options=req.model_options())
    report, d, text = _cli_clinical.unilateral_outputs(p, lateral_deg=DEFAULT_LATERAL_DEG,
                                                       patient=pm)
    return p, report, d, text


def _dose_response(p, pm, planned_mm, caption) -> DoseResponse:
    """Deviation left (horizontal PD) against the recession of the one-muscle plan ``p``'s
    muscle, 0 to past the cap and the exact dose, in the patient's eye of the plan (its
    pathology, force law, objective and paths; ``pm`` the request's patient model);
    unstable points are left out."""
    eye = case_from_plan(p, pm).patient_eye
    top_range = RECESSION_SEARCH_RANGE_M[1] / MM
    top = min(top_range, max(p.cap_mm, p.recession_mm) + 1.0)
    rs = np.linspace(0.0, top, DOSE_POINTS)
    mask = _stepwise.MUSCLE_MASKS[eye.muscle]
    # the muscle carrying the force ratio when it is not the recessed one (paretic)
    sick = None if eye.pathology_muscle in (None, eye.muscle) else eye.mask
    args = (eye.model, eye.primary_activations, mask, eye.force_ratio)
    xs, ys = [], []
    for k in range(0, DOSE_POINTS, 3):
        chunk = [float(r) for r in rs[k:k + 3]]
        try:
            devs = _stepwise.simulate_recessions(*args, chunk, sick)
            pairs = zip(chunk, devs)
        except NoSolutionError:
            pairs = []
            for r in chunk:
                try:
                    pairs.append((r, _stepwise.simulate_recession(*args, r, sick)))
                except NoSolutionError:
                    pass
        for r, d in pairs:
            xs.append(r)
            ys.append(d.horizontal_pd)
    return DoseResponse(eye.muscle, pm.side, xs, ys, planned_mm, p.recession_mm, p.cap_mm,
                        caption)


def compute(req: PlanRequest, clinical: bool = True) -> PlanResult:
    """The plan, its nine-gaze table pre- and post-op, Hess chart and dose response (with
    ``clinical=False`` the plan alone: what the JSON API returns).
    Raises InputProblem (the CLI's message) for what the CLI answers with exit status 2."""
    with _LOCK:
        try:
            return _compute(req, clinical)
        except InputProblem:
            raise
        except USER_ERRORS as exc:
            msg = str(exc)
            raise InputProblem(msg, _field_for_message(msg)) from None


def _compute(req: PlanRequest, clinical: bool = True) -> PlanResult:
    t = {"start": time.perf_counter()}
    pm = request_patient(req)
    t["patient"] = time.perf_counter()
    notes = []
    if req.measured is not None:
        notes.append(NINE_FIT_NOTICE)
    if req.deviation_from_table:
        notes.append(f"The deviation planned for, {req.deviation_pd:g} PD "
                     f"{'exo' if req.kind == 'exo' else 'eso'}tropia, is the primary position "
                     "of the nine-position table.")
    if req.procedure == "unilateral":
        p, report, plan_json, text = _plan_unilateral(req, pm)
        planned = p
        ops = (Operation("patient", p.muscle, "recession",
                                     float(p.rounded_recession_mm)),)
        case = case_from_plan(p, pm)
        description = f"unilateral {p.muscle} recession {p.rounded_recession_mm:g} mm"
        doses = [(f"{p.muscle} recession ({pm.side} eye)", p.rounded_recession_mm,
                  p.recession_mm, p.cap_mm, p.exceeds_cap)]
        residual, advice, inc = p.rounded_residual.horizontal_pd, p.advice, report.summary()
        t["plan"] = time.perf_counter()
        dose = None if not clinical else _dose_response(
            p, pm, p.rounded_recession_mm,
            f"one-muscle {p.muscle} recession, {pm.side} eye; planned "
            f"{p.rounded_recession_mm:.1f} mm")
    else:
        extra = {"bilateral": dict(share=req.share),
                 "recess-resect": dict(resect_cap_mm=req.resect_cap_mm,
                                       criterion=req.criterion)}[req.procedure]
        r = _procedures.plan_procedure(req.deviation_pd, req.kind, req.procedure, patient=pm,
                                       cap_mm=req.cap_mm, lateral_deg=DEFAULT_LATERAL_DEG,
                                       options=req.model_options(),
                                       **{k: v for k, v in extra.items() if v is not None})
        plan_json, planned = r.to_dict(), r
        text = format_procedure_plan(r)
        ops, case, description = r.operations_performed(), r.case, r.description
        doses = [(f"{d.muscle} {d.action} ({d.eye} eye, {d.side})", d.rounded_mm, d.exact_mm,
                  d.cap_mm, d.exceeds_cap) for d in r.doses]
        residual, advice, inc = (r.rounded_residual.horizontal_pd, r.advice,
                                 r.incomitance.summary())
        t["plan"] = time.perf_counter()
        dose = None
        if clinical:  # the one-muscle curve for reference: what one recession alone leaves
            try:
                p = _planning.plan(req.deviation_pd, req.kind, patient=pm, cap_mm=req.cap_mm,
                                   options=req.model_options())
                dose = _dose_response(
                    p, pm, None,
                    f"for reference: one-muscle {p.muscle} recession alone, {pm.side} eye "
                    f"(the {req.procedure} doses are in the plan)")
            except USER_ERRORS as exc:
                notes.append(f"No one-muscle dose-response curve: {exc}")
    t["dose"] = time.perf_counter()
    ng = chart = None
    if clinical:
        ng = _clinical.nine_gaze_for(case, ops, procedure=description,
                                     lateral_deg=DEFAULT_LATERAL_DEG)
        t["ninegaze"] = time.perf_counter()
        chart = _hess.hess_chart_for(case, ops, procedure=description)
        t["hess"] = time.perf_counter()
    u = None
    if req.uncertainty and (req.procedure != "bilateral" or req.share is None):
        from ..clinical.uncertainty import format_uncertainty
        from ..surgery.uncertainty import dose_uncertainty

        rr = (dict(resect_cap_mm=req.resect_cap_mm, criterion=req.criterion)
              if req.procedure == "recess-resect" else {})
        u = dose_uncertainty(req.deviation_pd, req.kind, patient=pm, cap_mm=req.cap_mm,
                             draws=UNCERTAINTY_DRAWS, procedure=req.procedure,
                             options=req.model_options(), **rr)
        plan_json = dict(plan_json, uncertainty=u.to_dict())
        text += "\n" + format_uncertainty(u)
        t["uncertainty"] = time.perf_counter()
    elif req.uncertainty:
        notes.append(UNCERTAINTY_TWO_MUSCLE)
    else:
        notes.append(UNCERTAINTY_NOTICE)
    require_finite(planned, "plan")  # in memory: to_dict writes a non-finite number as null
    keys = list(t)
    timings = {k: (t[k] - t[prev]) * 1e3 for prev, k in zip(keys, keys[1:])}
    return PlanResult(request=req, patient=patient_label(pm), side=pm.side,
                      plan_text=text, plan_json=plan_json, dose_lines=doses,
                      residual_pd=residual, advice=advice, incomitance=inc, ninegaze=ng,
                      ninegaze_text="" if ng is None else _cli_clinical.format_nine_gaze(ng),
                      hess=chart,
                      dose_response=dose, notes=notes, timings_ms=timings, uncertainty=u)


def plan_from_form(form, upload=None, clinical: bool = True) -> PlanResult:
    return compute(read_form(form, upload), clinical)


def plan_json_text(result: PlanResult) -> str:
    """The plan as ``pineye plan --json`` prints it."""
    return to_json_text(result.plan_json, indent=2)


# ----------------------------------------------------------------------------- figures


def _figure(width_in, height_in):
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in))


def _save(fig, fmt: str, dpi: int = 100) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()


def uncertainty_png(u, dpi: int = 100) -> bytes:
    """Probability of success vs dose (:func:`pineye.clinical.uncertainty.uncertainty_figure`)."""
    from ..clinical.uncertainty import uncertainty_figure

    return _save(uncertainty_figure(u), "png", dpi)


def hess_figure(chart, fmt: str = "png", dpi: int = 100) -> bytes:
    """The Hess chart (:func:`pineye.clinical.hess.hess_figure`) as PNG/SVG/PDF bytes."""
    return _save(_hess.hess_figure(chart), fmt, dpi)


def dose_response_figure(dr: DoseResponse, deviation_pd: float, kind: str, fmt: str = "png",
                         dpi: int = 100) -> bytes:
    """Deviation left (horizontal PD, + exo) against the recession (mm of sclera)."""
    fig = _figure(5.6, 4.0)
    ax = fig.subplots()
    ax.axhline(0, color="0.6", lw=0.8)
    ax.plot(dr.recessions_mm, dr.horizontal_pd, "-o", ms=3, color="tab:blue",
            label="model: deviation left")
    ax.axvspan(dr.cap_mm, max(dr.recessions_mm + [dr.cap_mm]) + 0.5, color="0.9", zorder=0,
               label=f"beyond the {dr.cap_mm:g} mm cap")
    if dr.exact_mm is not None:
        ax.axvline(dr.exact_mm, color="0.4", ls=":", lw=1,
                   label=f"exact correction {dr.exact_mm:.2f} mm")
    if dr.planned_mm is not None:
        ax.axvline(dr.planned_mm, color="tab:red", lw=1.4,
                   label=f"planned {dr.planned_mm:.1f} mm (0.5 mm grid)")
    ax.set_xlim(0, max(dr.recessions_mm + [dr.cap_mm]) + 0.5)
    ax.set_xlabel(f"{dr.muscle} recession (mm of sclera)")
    ax.set_ylabel("horizontal deviation left (PD, + exo / - eso)")
    dev = "exotropia" if kind == "exo" else "esotropia"
    ax.set_title(f"dose response: {deviation_pd:g} PD {dev}\n{dr.caption}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.13, top=0.86)
    return _save(fig, fmt, dpi)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


# ----------------------------------------------------------------------------- warm-up


def warm_up(log=print) -> dict:
    """Compile what a plan page runs (the first plan in a process compiles for seconds):
    a unilateral plan page, and the two-muscle procedures; the figures are drawn once, for
    the first (the same code draws every procedure's). Returns the seconds per step."""
    out = {}
    for k, procedure in enumerate(PROCEDURES):
        t0 = time.perf_counter()
        form = {"eye": "right", "direction": "exo", "deviation": "25", "procedure": procedure}
        result = plan_from_form(form)
        if k == 0:
            hess_figure(result.hess)
            if result.dose_response is not None:
                dose_response_figure(result.dose_response, 25.0, "exo")
        out[procedure] = time.perf_counter() - t0
        log(f"pineye serve: warm-up, {procedure} plan page compiled in {out[procedure]:.1f} s")
    return out
