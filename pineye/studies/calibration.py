r"""Calibration of one global plant parameter, the planning tone, to emmetropic clinical data.

**What is fitted.** One parameter only: the tonic activation level t of the activation QP
(:mod:`pineye.activation`; the healthy activations are the least-squares change from a
uniform tone t that holds primary gaze). Nothing else of the plant changes, and nothing is
fitted to myopic eyes: the data are the unilateral LR recession intervals for exotropia
(:func:`.clinical.intervals`) at 15-25 PD, the model is the emmetropic eye.

**Objective.** With r*_k(t) the planned recession (mm) at the interval's deviation D_k,
[lo_k, hi_k] its clinical interval and m_k its midpoint, the default objective is

.. math:: J_{mid}(t) = \frac1K \sum_k (r^*_k(t) - m_k)^2 \quad (\text{mm}^2).

Why not the validation metric itself, :math:`J_{int}(t) = \frac1K\sum_k
\max(lo_k - r^*_k, 0, r^*_k - hi_k)` (mm)? It is zero on a whole range of tones (every
prediction inside its interval) with zero gradient there, so its minimiser is not unique
and an optimiser returns an arbitrary point of that range. :math:`J_{mid}` is smooth, has
one minimiser, and puts the predictions in the centre of the doses surgeons use. Both are
reported before and after; ``objective="interval"`` minimises :math:`J_{int}` instead.

**Method (deterministic).** J on a grid of tones over ``TONE_BOUNDS`` = [0.02, 0.30]
(step 0.01), then scipy's bounded Brent search (``minimize_scalar(method="bounded")``,
xatol 1e-6) between the grid neighbours of the best grid point; the result is rounded to 6
decimals and re-evaluated. A tone at which a plan fails (no pathology explains a deviation:
at low tone the muscles have too little activation for a force change to act on) scores
``FAIL_PENALTY``. The same table and eye always give the same tone.

**Before** is the uncalibrated model, ``activation.DEFAULT_TONE``, whatever calibration
file is installed, so that a calibration never depends on a previous one.
"""

from __future__ import annotations

from ..outputs import writing

import datetime as _dt
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..version import __version__
from ..surgery import arguments, calibrations, stepwise
from ..solvers.activation import DEFAULT_TONE
from . import check_finite, prepare_outputs, write_csv
from .clinical import ClinicalTable, interval_error, intervals, load_clinical_table
from .pipeline import planned_recession
from ..errors import PineyeError, InputError, NoSolutionError, SolverError, Status

TONE_BOUNDS = (0.02, 0.30)
GRID_STEP = 0.01
MAX_GRID_POINTS = 101  # tones on the calibration grid (the default step gives 29)
OBJECTIVES = ("midpoint", "interval")
FAIL_PENALTY = 1e3  # objective units; far above any value of a working tone
CALIBRATION_PD_RANGE = (15.0, 25.0)
FITTED_PARAMETER = "tone"


@dataclass(frozen=True)
class ToneEvaluation:
    tone: float
    recessions_mm: tuple  # per interval, None where the plan failed
    midpoint_objective_mm2: float  # J_mid (FAIL_PENALTY if any failed)
    interval_error_mm: float  # J_int (FAIL_PENALTY if any failed)
    status: str


@dataclass(frozen=True)
class CalibrationResult:
    parameter: str
    tone: float
    tone_before: float
    objective: str
    bounds: tuple
    pd_range: tuple
    pds: tuple
    intervals_mm: tuple  # ((lo, hi), ...) per PD
    before: ToneEvaluation
    after: ToneEvaluation
    scan: tuple  # ToneEvaluation on the grid
    evaluations: int
    table: str
    sources: tuple
    patient: str
    method: str
    activation_objective: str = "activation"  # the QP's objective (pineye.model.objective)

    @property
    def improves_interval_error(self) -> bool:
        return self.after.interval_error_mm < self.before.interval_error_mm

    def objective_value(self, which: str) -> float:
        ev = self.before if which == "before" else self.after
        return ev.midpoint_objective_mm2 if self.objective == "midpoint" else ev.interval_error_mm


def calibration_intervals(table: ClinicalTable, pd_range=CALIBRATION_PD_RANGE):
    """The unilateral LR exotropia intervals with PD in ``pd_range`` (the calibration data)."""
    ivs = [iv for iv in intervals(table, "unilateral recession", "LR", "exo")
           if pd_range[0] <= iv.pd <= pd_range[1]]
    if not ivs:
        raise InputError(f"{table.path} has no unilateral LR exotropia validation intervals "
                         f"between {pd_range[0]:g} and {pd_range[1]:g} PD to calibrate on")
    return tuple(ivs)


def evaluate_tone(tone: float, ivs, pm) -> ToneEvaluation:
    """r*(D_k) at ``tone`` for each interval and both objectives (see module docstring)."""
    tone = float(tone)
    try:
        act = stepwise.healthy_activations(pm, tone=tone)
    except (PineyeError, ValueError) as exc:
        return ToneEvaluation(tone, (None,) * len(ivs), FAIL_PENALTY, FAIL_PENALTY,
                              f"failed: {exc}")
    recs, status = [], "ok"
    for iv in ivs:
        try:
            recs.append(planned_recession(pm, act.activations, "exo", iv.pd,
                                          tone=tone).recession_mm)
        except PineyeError as exc:
            recs.append(None)
            if status == "ok":
                status = f"failed at {iv.pd:g} PD: {exc}"
    if status != "ok":
        return ToneEvaluation(tone, tuple(recs), FAIL_PENALTY, FAIL_PENALTY, status)
    r = np.array(recs)
    mid = np.array([iv.midpoint_mm for iv in ivs])
    err = interval_error(r, [iv.min_mm for iv in ivs], [iv.max_mm for iv in ivs])
    return ToneEvaluation(tone, tuple(float(x) for x in r), float(np.mean((r - mid) ** 2)),
                          float(np.mean(err)), "ok")


def _value(ev: ToneEvaluation, objective: str) -> float:
    return ev.midpoint_objective_mm2 if objective == "midpoint" else ev.interval_error_mm


def calibrate(table: ClinicalTable | None = None, *, patient=None,
              pd_range=CALIBRATION_PD_RANGE, bounds=TONE_BOUNDS, grid_step: float = GRID_STEP,
              objective: str = "midpoint", tone_before: float = DEFAULT_TONE,
              activation_objective: str | None = None) -> CalibrationResult:
    """Fit the planning tone to the emmetropic clinical intervals (see module docstring).
    ``objective`` is the calibration's loss; ``activation_objective`` the activation QP's
    (:mod:`pineye.model.objective`; default: the patient model's): a tone is calibrated for
    one activation objective."""
    from scipy.optimize import minimize_scalar

    from ..checks import choice, number, vector

    choice(objective, "objective", tuple(OBJECTIVES))
    lo, hi = vector(bounds, "tone bounds", 2, lo=0.0, hi=1.0)
    if not lo < hi:
        raise InputError(f"tone bounds must satisfy 0 <= lower < upper <= 1, got {bounds}")
    # At most MAX_GRID_POINTS plans per calibration PD: a finer grid runs for hours.
    grid_step = number(grid_step, "grid step", (hi - lo) / (MAX_GRID_POINTS - 1), hi - lo)
    table = load_clinical_table() if table is None else table
    ivs = calibration_intervals(table, pd_range)
    pm = arguments.resolve_patient(patient, objective=activation_objective)

    n = int(round((hi - lo) / grid_step)) + 1
    grid = np.linspace(lo, hi, n)
    scan = tuple(evaluate_tone(t, ivs, pm) for t in grid)
    values = np.array([_value(ev, objective) for ev in scan])
    if np.all(values >= FAIL_PENALTY):
        raise SolverError(f"no tone in [{lo:g}, {hi:g}] gives a plan at every calibration "
                           f"PD ({scan[0].status})")
    k = int(np.argmin(values))  # first minimum: deterministic on ties (flat J_int)
    evaluations = len(scan)
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n - 1)]
    cache = {}

    def f(t):
        ev = evaluate_tone(t, ivs, pm)
        cache[float(t)] = ev
        return _value(ev, objective)

    best = float(grid[k])
    if b > a:
        res = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": 1e-6})
        evaluations += int(res.nfev)
        if float(res.fun) <= values[k]:
            best = float(res.x)
    tone = round(best, 6)
    after = evaluate_tone(tone, ivs, pm)
    before = evaluate_tone(tone_before, ivs, pm)
    evaluations += 2
    for ev in (after, before):
        if ev.status != "ok":
            raise SolverError(f"calibration: the plan fails at tone {ev.tone:g}: {ev.status}")
    method = (f"grid over tone [{lo:g}, {hi:g}] step {grid_step:g}, then scipy "
              f"minimize_scalar(method='bounded', xatol=1e-6) between the grid neighbours of "
              f"the best grid point; rounded to 6 decimals. Objective '{objective}': "
              + ("mean squared distance (mm^2) of r* to the interval midpoints"
                 if objective == "midpoint" else "mean interval error (mm)")
              + f" over the unilateral LR exotropia intervals at {pd_range[0]:g}-"
              f"{pd_range[1]:g} PD, emmetropic eye")
    return CalibrationResult(
        parameter=FITTED_PARAMETER, tone=tone, tone_before=float(tone_before),
        objective=objective, bounds=(lo, hi), pd_range=tuple(pd_range),
        pds=tuple(iv.pd for iv in ivs), intervals_mm=tuple((iv.min_mm, iv.max_mm) for iv in ivs),
        before=before, after=after, scan=scan, evaluations=evaluations, table=table.path,
        sources=tuple(dict.fromkeys(s for iv in ivs for s in iv.sources)),
        patient=_patient_label(pm), method=method,
        activation_objective=pm.patient.objective.name)


def _patient_label(pm) -> str:
    """The patient file, relative to the repository when it is a shipped one (the record is
    shipped: no machine-specific paths)."""
    from ..model.patient import SHIPPED_PATIENTS_DIR

    if pm.path is None:
        return pm.name
    path = Path(pm.path).resolve()
    try:
        return str(path.relative_to(SHIPPED_PATIENTS_DIR.resolve().parent))
    except ValueError:
        return str(path)


def calibration_record(result: CalibrationResult, date: str | None = None) -> dict:
    """The content of calibration.json: the tone and its provenance."""
    def ev(e):
        return {"tone": e.tone,
                "recessions_mm": {f"{pd:g}": r for pd, r in zip(result.pds, e.recessions_mm)},
                "midpoint_objective_mm2": e.midpoint_objective_mm2,
                "mean_interval_error_mm": e.interval_error_mm}

    for e in (result.before, result.after):
        for v in (e.midpoint_objective_mm2, e.interval_error_mm, *e.recessions_mm):
            check_finite(v, "calibration result")
    return {
        "tone": result.tone,
        "fitted_parameters": [result.parameter],
        "description": ("planning tone: uniform tonic activation the healthy activations are "
                        "the least-squares change from (pineye.activation); read by "
                        "pineye.surgery.calibrations.default_tone()"),
        "bounds": list(result.bounds),
        "objective": result.objective,
        "objective_before": result.objective_value("before"),
        "objective_after": result.objective_value("after"),
        "before": ev(result.before),
        "after": ev(result.after),
        "pd_range": list(result.pd_range),
        "intervals_mm": {f"{pd:g}": list(iv) for pd, iv in zip(result.pds, result.intervals_mm)},
        "table": result.table,
        "sources": list(result.sources),
        "patient": result.patient,
        "activation_objective": result.activation_objective,
        "method": result.method,
        "evaluations": result.evaluations,
        "date": date or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "pineye_version": __version__,
    }


def write_calibration_file(result: CalibrationResult, path=None, *, force: bool = False,
                           allow_worse: bool = False) -> Path:
    """Write a calibration file (default: :func:`pineye.surgery.calibrations.user_calibration_file`,
    in the user's configuration directory; never the installed package, whose shipped
    calibration every plan reads unless given another). Refuses to overwrite without ``force`` and,
    unless ``allow_worse``, to write a tone that does not lower the mean interval error of
    the uncalibrated model (RuntimeError)."""
    from ..outputs import check_outputs, write_text

    path = calibrations.user_calibration_file() if path is None else Path(path)
    check_outputs(path.parent, [path.name], force)
    check_improves(result, allow_worse)
    record = calibration_record(result)
    return write_text(path, json.dumps(record, indent=2) + "\n", force=force)


def check_improves(result: CalibrationResult, allow_worse: bool = False) -> None:
    """NoSolutionError unless the fitted tone lowers the mean interval error (or
    ``allow_worse``): such a calibration is not saved, and no report is left of it."""
    if not allow_worse and not result.improves_interval_error:
        raise NoSolutionError(
            f"the fitted tone {result.tone:g} does not lower the mean interval error "
            f"({result.before.interval_error_mm:.4f} mm at tone {result.tone_before:g} -> "
            f"{result.after.interval_error_mm:.4f} mm); not written (allow_worse / "
            "--allow-worse writes it anyway)", status=Status.INFEASIBLE, solver="calibration",
            value=result.after.interval_error_mm, bound=result.before.interval_error_mm)


REPORT_FILES = ("calibration_scan.csv", "calibration_validation.csv", "calibration.png")


def write_calibration_report(result: CalibrationResult, out_dir, *, force: bool = False) -> dict:
    """calibration_scan.csv (objective on the tone grid), calibration_validation.csv (per PD
    before/after) and calibration.png; returns {name: path}."""
    final = prepare_outputs(out_dir, REPORT_FILES, force)
    with writing(out_dir, REPORT_FILES, force) as paths:
        head = [f"pineye calibration of '{result.parameter}': {result.method}",
                f"table {result.table}; patient {result.patient}"]
        scan_rows = []
        for ev in result.scan:
            ok = ev.status == "ok"
            scan_rows.append({"tone": ev.tone,
                              "midpoint_objective_mm2": ev.midpoint_objective_mm2 if ok else None,
                              "mean_interval_error_mm": ev.interval_error_mm if ok else None,
                              **{f"r_{pd:g}pd_mm": r for pd, r in zip(result.pds, ev.recessions_mm)},
                              "status": ev.status})
        write_csv(paths["calibration_scan.csv"],
                  ["tone", "midpoint_objective_mm2", "mean_interval_error_mm",
                   *[f"r_{pd:g}pd_mm" for pd in result.pds], "status"], scan_rows, comments=head)
        val_rows = []
        for which, ev in (("before", result.before), ("after", result.after)):
            for pd, (lo, hi), r in zip(result.pds, result.intervals_mm, ev.recessions_mm):
                val_rows.append({"calibration": which, "tone": ev.tone, "pd": pd, "min_mm": lo,
                                 "max_mm": hi, "predicted_mm": r,
                                 "error_mm": interval_error(r, lo, hi)})
        write_csv(paths["calibration_validation.csv"],
                  ["calibration", "tone", "pd", "min_mm", "max_mm", "predicted_mm", "error_mm"],
                  val_rows, comments=head)
        plot_calibration(result, paths["calibration.png"])
    return final


def plot_calibration(result: CalibrationResult, path):
    from . import figures

    fig, (ax1, ax2) = figures.new_figure(1, 2, size=(10.4, 4.2))
    ok = [ev for ev in result.scan if ev.status == "ok"]
    t = [ev.tone for ev in ok]
    ax1.plot(t, [ev.midpoint_objective_mm2 for ev in ok], "o-", ms=3,
             label="mean squared distance to midpoints (mm$^2$)")
    ax1.plot(t, [ev.interval_error_mm for ev in ok], "s-", ms=3, label="mean interval error (mm)")
    ax1.axvline(result.tone, color="tab:red", linestyle="--", label=f"fitted {result.tone:.4g}")
    ax1.axvline(result.tone_before, color="0.5", linestyle=":",
                label=f"uncalibrated {result.tone_before:g}")
    ax1.set_xlabel("tone (activation)")
    ax1.set_ylabel("objective")
    ax1.set_yscale("symlog", linthresh=1e-2)
    ax1.set_ylim(bottom=0.0)
    ax1.legend(fontsize=7)
    ax1.grid(True, linewidth=0.3)
    ax1.set_title("objective over the tone grid (LR, exotropia, 15-25 PD)", fontsize=9)
    pds = np.array(result.pds)
    lo = np.array([iv[0] for iv in result.intervals_mm])
    hi = np.array([iv[1] for iv in result.intervals_mm])
    ax2.errorbar(pds, 0.5 * (lo + hi), yerr=0.5 * (hi - lo), fmt="none", ecolor="0.45",
                 capsize=5, label="clinical intervals")
    if len(pds) > 1:
        ax2.fill_between(pds, lo, hi, **figures.GREY_ZONE)
    ax2.plot(pds, result.before.recessions_mm, "o--", color="0.4",
             label=f"before (tone {result.tone_before:g})")
    ax2.plot(pds, result.after.recessions_mm, "o-", color="black",
             label=f"after (tone {result.tone:.4g})")
    figures.recession_axes(ax2, "r* before and after calibration")
    ax2.legend(fontsize=7)
    figures.save_figure(fig, path)
    return path


def run_calibration(out_dir=None, *, table=None, patient=None, objective: str = "midpoint",
                    calibration_file=None, write: bool = True, force: bool = False,
                    allow_worse: bool = False, grid_step: float = GRID_STEP,
                    activation_objective: str | None = None):
    """Calibrate; write the calibration file (unless ``write=False``) and, with ``out_dir``,
    the report. Existing files are checked before the fit. Returns (result, {name: path})."""
    tab = table if isinstance(table, ClinicalTable) else load_clinical_table(table)
    from ..checks import user_path
    from ..outputs import check_outputs

    target = (calibrations.user_calibration_file() if calibration_file is None
              else user_path(calibration_file, "calibration file"))
    if write:
        check_outputs(target.parent, [target.name], force)
    if out_dir is not None:
        prepare_outputs(out_dir, REPORT_FILES, force)
    result = calibrate(tab, patient=patient, objective=objective, grid_step=grid_step,
                       activation_objective=activation_objective)
    if write:  # refuse before the report: a calibration not saved leaves nothing behind
        check_improves(result, allow_worse)
    paths = {}
    if out_dir is not None:
        paths.update(write_calibration_report(result, out_dir, force=force))
    if write:
        paths["calibration.json"] = write_calibration_file(result, target, force=force,
                                                           allow_worse=allow_worse)
    return result, paths


__all__ = ["calibrate", "run_calibration", "write_calibration_file", "calibration_record",
           "evaluate_tone", "CalibrationResult", "TONE_BOUNDS", "FITTED_PARAMETER"]
