r"""Validation of planned recessions against clinical intervals.

For each validation interval :math:`[r_{min}, r_{max}]` at deviation D (PD) of the clinical
table the planner (:func:`pineye.surgery.planning.plan`, emmetropic eye unless told otherwise) gives
r*(D), and the error is the distance to the interval,
:math:`e = \max(r_{min} - r^*, 0, r^* - r_{max})` mm (:func:`.clinical.interval_error`).
The headline is the mean error over 15-25 PD for exotropia, LR (the primary validation case).

* r* is the exact, unrounded recession, also above the safety cap (the plan reports the cap
  separately): the model is scored on what it predicts, not on what the cap allows.
* **Unilateral** cases are scored: LR for exotropia (derived intervals 15/20/25 PD) and MR
  for esotropia where a unilateral MR source exists (Hunter 10 PD, Zak 16 PD).
* **Bilateral** rows (bilateral LR for XT, bilateral MR for ET) are *not* scored against the
  one-muscle model. They are compared, for information only, under Hunter's rule that each
  muscle operated by the listed amount corrects half the deviation: the bilateral dose at D
  PD is set beside the unilateral model's r*(D/2). That rule assumes the two eyes' effects add
  and that one eye's half-correction behaves like a unilateral plan for D/2: an assumption
  the model does not test.
"""

from __future__ import annotations

from ..outputs import writing

import math
from dataclasses import dataclass, field

import numpy as np

from ..surgery import arguments, calibrations, planning
from ..surgery.operations import default_caps_mm
from . import prepare_outputs, write_csv
from .clinical import ClinicalTable, interval_error, intervals, load_clinical_table
from ..errors import PineyeError, InputError

VALIDATION_PD_RANGE = (15.0, 25.0)
CURVE_PDS = {"exo": np.arange(10.0, 40.0 + 1e-9, 1.0), "eso": np.arange(5.0, 40.0 + 1e-9, 1.0)}
UNILATERAL = "unilateral recession"
BILATERAL = "bilateral recession"
HUNTER_HALF = "bilateral dose vs unilateral model at half the deviation (Hunter; not scored)"


@dataclass(frozen=True)
class Prediction:
    """The planner's recession for one deviation; ``recession_mm`` is None when it failed."""

    pd: float
    kind: str
    muscle: str
    recession_mm: float | None
    rounded_mm: float | None
    exceeds_cap: bool | None
    status: str  # "ok" or "failed: <reason>"


def predict(pd: float, kind: str = "exo", *, patient=None, tone=None,
            pulleys: str = "active") -> Prediction:
    """r*(pd) from :func:`pineye.surgery.planning.plan`; a failure is recorded, not raised."""
    muscle = arguments.KINDS[kind]
    try:
        p = planning.plan(pd, kind, patient=patient, tone=tone, pulleys=pulleys)
    except PineyeError as exc:
        return Prediction(float(pd), kind, muscle, None, None, None, f"failed: {exc}")
    if not math.isfinite(p.recession_mm):
        return Prediction(float(pd), kind, muscle, None, None, None, "failed: non-finite recession")
    return Prediction(float(pd), kind, muscle, p.recession_mm, p.rounded_recession_mm,
                      p.exceeds_cap, "ok")


@dataclass(frozen=True)
class ValidationRow:
    procedure: str
    muscle: str
    kind: str
    comparison: str  # "unilateral" or HUNTER_HALF
    scored: bool
    pd_clinical: float  # the deviation the clinical row is about
    pd_model: float  # the deviation given to the planner
    min_mm: float
    max_mm: float
    dose_basis: str
    interval_status: str  # derived / published
    sources: str
    predicted_mm: float | None
    exceeds_cap: bool | None
    error_mm: float | None
    inside: bool | None
    status: str


@dataclass(frozen=True)
class ValidationResult:
    patient: str
    tone: float
    table: str
    rows: tuple[ValidationRow, ...]
    curves: dict  # kind -> tuple[Prediction, ...] on a fine PD grid
    pd_range: tuple[float, float]
    summary: dict = field(default_factory=dict)
    objective: str = "activation"  # the activation objective (pineye.model.objective)

    def mean_error(self, kind: str = "exo", pd_range=None):
        """Mean interval error (mm) of the scored unilateral rows of ``kind`` whose PD lies in
        ``pd_range`` (default: the result's range); None when there are none."""
        return mean_interval_error(self.rows, kind, self.pd_range if pd_range is None else pd_range)


def mean_interval_error(rows, kind: str = "exo", pd_range=VALIDATION_PD_RANGE):
    """Mean error (mm) over scored rows of ``kind`` in ``pd_range``; None if there are none.

    A scored row whose prediction failed makes the mean undefined: ValueError."""
    lo, hi = pd_range
    sel = [r for r in rows if r.scored and r.kind == kind and lo <= r.pd_clinical <= hi]
    if not sel:
        return None
    failed = [r for r in sel if r.error_mm is None]
    if failed:
        raise InputError(f"no prediction at {', '.join(f'{r.pd_clinical:g}' for r in failed)} "
                         f"PD ({failed[0].status}); the mean error is undefined")
    return float(np.mean([r.error_mm for r in sel]))


def _mean_or_none(rows, kind, pd_range):
    try:
        return mean_interval_error(rows, kind, pd_range)
    except ValueError:
        return None


def _row(iv, comparison, scored, pd_model, pred: Prediction) -> ValidationRow:
    ok = pred.recession_mm is not None
    err = interval_error(pred.recession_mm, iv.min_mm, iv.max_mm) if ok else None
    return ValidationRow(
        procedure=iv.procedure, muscle=iv.muscle, kind=iv.deviation_kind, comparison=comparison,
        scored=scored, pd_clinical=iv.pd, pd_model=pd_model, min_mm=iv.min_mm, max_mm=iv.max_mm,
        dose_basis=iv.dose_basis, interval_status=iv.status, sources="; ".join(iv.sources),
        predicted_mm=pred.recession_mm, exceeds_cap=pred.exceeds_cap, error_mm=err,
        inside=None if err is None else err == 0.0, status=pred.status)


def validate(table: ClinicalTable | None = None, *, patient=None, tone=None,
             pd_range=VALIDATION_PD_RANGE, curve_pds=None, include_bilateral: bool = True,
             kinds=("exo", "eso"), objective: str | None = None) -> ValidationResult:
    """Score the planner against the validation intervals of ``table`` (bundled by default).

    ``tone`` None uses :func:`pineye.surgery.calibrations.default_tone` (the calibration when present).
    ``curve_pds``: {kind: PDs} of the fine prediction curves (default ``CURVE_PDS``; pass {}
    for none); ``objective``: the activation objective (default: the patient model's).
    Raises ValueError when the table has no unilateral LR exotropia intervals.
    """
    from ..checks import number

    table = load_clinical_table() if table is None else table
    tone = (calibrations.default_tone() if tone is None
            else number(tone, "tone (activation)", 0.0, 1.0))
    pm = arguments.resolve_patient(patient, objective=objective)
    rows = []
    for kind in kinds:
        muscle = arguments.KINDS[kind]
        uni = intervals(table, UNILATERAL, muscle, kind)
        if kind == "exo" and not uni:
            raise InputError(f"{table.path} has no validation intervals for unilateral LR "
                             "recession in exotropia (procedure 'unilateral recession', muscle "
                             "LR, deviation_kind exo, use validation)")
        for iv in uni:
            rows.append(_row(iv, "unilateral", True, iv.pd,
                             predict(iv.pd, kind, patient=pm, tone=tone)))
        if include_bilateral:
            for iv in intervals(table, BILATERAL, muscle, kind):
                rows.append(_row(iv, HUNTER_HALF, False, iv.pd / 2,
                                 predict(iv.pd / 2, kind, patient=pm, tone=tone)))
    grids = CURVE_PDS if curve_pds is None else curve_pds
    curves = {kind: tuple(predict(float(pd), kind, patient=pm, tone=tone) for pd in grids[kind])
              for kind in kinds if kind in grids}
    summary = {}
    for kind in kinds:
        scored = [r for r in rows if r.scored and r.kind == kind]
        summary[kind] = {
            "muscle": arguments.KINDS[kind],
            "n_scored": len(scored),
            "n_in_range": sum(pd_range[0] <= r.pd_clinical <= pd_range[1] for r in scored),
            "n_failed": sum(r.error_mm is None for r in scored),
            # None when nothing is scored or a scored prediction failed (see n_failed)
            "mean_error_in_range_mm": _mean_or_none(rows, kind, pd_range),
            "mean_error_all_mm": _mean_or_none(rows, kind, (0.0, math.inf)),
        }
    return ValidationResult(patient=pm.name if pm.path is None else str(pm.path), tone=tone,
                            table=table.path, rows=tuple(rows), curves=curves,
                            pd_range=tuple(pd_range), summary=summary,
                            objective=pm.patient.objective.name)


VALIDATION_FIELDS = ("procedure", "muscle", "kind", "comparison", "scored", "pd_clinical",
                     "pd_model", "min_mm", "max_mm", "dose_basis", "interval_status",
                     "predicted_mm", "exceeds_cap", "error_mm", "inside", "status", "sources")
CURVE_FIELDS = ("kind", "muscle", "pd", "recession_mm", "rounded_mm", "exceeds_cap", "status")


def write_validation(result: ValidationResult, out_dir, *, force: bool = False,
                     table: ClinicalTable | None = None) -> dict:
    """validation.csv (scored and informative rows), validation_curve.csv (fine grid) and
    validation.png (predicted curves over the grey clinical band); returns {name: path}."""
    final = prepare_outputs(out_dir, ("validation.csv", "validation_curve.csv",
                                      "validation.png"), force)
    with writing(out_dir, ("validation.csv", "validation_curve.csv",
                                      "validation.png"), force) as paths:
        mean = result.summary
        comments = [f"pineye validation: patient {result.patient}, tone {result.tone:.6g}, "
                    f"table {result.table}",
                    "error_mm = distance of the predicted recession to [min_mm, max_mm] (0 inside); "
                    "predicted_mm is r* (unrounded, also above the cap)"]
        for kind, s in mean.items():
            if s["mean_error_in_range_mm"] is not None:
                comments.append(f"mean error {kind} ({s['muscle']}) over {result.pd_range[0]:g}-"
                                f"{result.pd_range[1]:g} PD: {s['mean_error_in_range_mm']:.4f} mm "
                                f"(n = {s['n_in_range']})")
        write_csv(paths["validation.csv"], VALIDATION_FIELDS,
                  [r.__dict__ for r in result.rows], comments=comments)
        write_csv(paths["validation_curve.csv"], CURVE_FIELDS,
                  [{"kind": p.kind, "muscle": p.muscle, "pd": p.pd, "recession_mm": p.recession_mm,
                    "rounded_mm": p.rounded_mm, "exceeds_cap": p.exceeds_cap, "status": p.status}
                   for preds in result.curves.values() for p in preds],
                  comments=comments[:1])
        plot_validation(result, paths["validation.png"], table=table)
    return final


def plot_validation(result: ValidationResult, path, table: ClinicalTable | None = None):
    from . import figures

    table = load_clinical_table() if table is None else table
    kinds = [k for k in ("exo", "eso") if k in result.curves or
             any(r.kind == k for r in result.rows)]
    fig, axes = figures.new_figure(1, len(kinds), size=(5.2 * len(kinds), 4.4))
    axes = np.atleast_1d(axes)
    caps = default_caps_mm()
    for ax, kind in zip(axes, kinds):
        muscle = arguments.KINDS[kind]
        uni = [r for r in result.rows if r.kind == kind and r.scored]
        ivs = intervals(table, UNILATERAL, muscle, kind)
        if len(ivs) > 1 and all(iv.max_mm > iv.min_mm for iv in ivs):
            figures.clinical_band(ax, ivs, label="clinical intervals (unilateral)")
        elif uni:
            ax.errorbar([r.pd_clinical for r in uni], [0.5 * (r.min_mm + r.max_mm) for r in uni],
                        yerr=[0.5 * (r.max_mm - r.min_mm) for r in uni], fmt="s", color="0.3",
                        capsize=4, label="unilateral clinical points (scored)")
        figures.reference_rows(ax, table.select(UNILATERAL, muscle, kind, use="reference"),
                               label="published unilateral")
        bil = [r for r in result.rows if r.kind == kind and not r.scored]
        if bil:
            ax.plot([r.pd_model for r in bil], [r.min_mm for r in bil], "o", mfc="none",
                    color="tab:green", label="bilateral dose at half the deviation (Hunter)")
        preds = [p for p in result.curves.get(kind, ()) if p.recession_mm is not None]
        if preds:
            ax.plot([p.pd for p in preds], [p.recession_mm for p in preds], color="black",
                    label=f"pineye r* (tone {result.tone:.3g})")
        figures.recession_axes(ax, f"unilateral {muscle} recession, "
                               f"{'exotropia' if kind == 'exo' else 'esotropia'}",
                               cap_mm=caps.get(muscle))
        ax.legend(fontsize=7, loc="lower right")
    figures.save_figure(fig, path)
    return path


def run_validation(out_dir=None, *, table=None, patient=None, tone=None, force: bool = False,
                   objective: str | None = None):
    """:func:`validate` with the table from a path (or None), writing files when ``out_dir``
    is given. Returns (result, {name: path})."""
    from ..checks import number

    if tone is not None:  # a bad tone would fail every row: refuse it first
        number(tone, "tone (activation)", 0.0, 1.0)
    tab = table if isinstance(table, ClinicalTable) else load_clinical_table(table)
    if out_dir is not None:  # fail on an existing file before spending time on the study
        prepare_outputs(out_dir, ("validation.csv", "validation_curve.csv", "validation.png"),
                        force)
    result = validate(tab, patient=patient, tone=tone, objective=objective)
    paths = write_validation(result, out_dir, force=force, table=tab) if out_dir else {}
    return result, paths
