r"""Myopia study: recession against deviation for the emmetropic and the
myopic eyes, their differences, efficacy, and the large-angle case.

For every eye model (default: the shipped emmetropic, -3, -6 and -9 D patients, loaded with
:func:`pineye.surgery.arguments.resolve_patient`) and deviation D on a PD grid (default 10-40 PD in
5 PD steps), :func:`pineye.surgery.planning.plan` gives r*(D) (mm of sclera, unrounded; above the
safety cap too, where ``exceeds_cap`` says so; the curves use r*). Reported per eye and D:

* r*, the 0.5 mm plan (capped), whether r* exceeds the cap;
* :math:`\Delta r = r^*_{eye}(D) - r^*_{emmetropic}(D)` (mm);
* efficacy :math:`D / r^*` (PD/mm, the average correction per mm, as dose-response slopes
  are usually quoted) and the local slope :math:`dD/dr` (PD/mm, central differences on the
  grid, one-sided at its ends).

**Large-angle case** (default 35 PD exotropia, LR): for each eye the patient-specific r*, the
residual deviation the standard cap leaves (recessing the cap, 10 mm for LR), the
patient-specific dose on the 0.5 mm grid with the cap ignored and the residual it leaves,
and the residual the eye keeps if it receives the emmetropic eye's r* (a table dose made
for the average eye, cap ignored): the standard plan and the patient-specific plan side by
side. Residuals are simulated on the eye's own fitted pathology (+ = exo).

Published slopes (``data/clinical_slopes.csv``) are printed beside the model's for context;
nothing is fitted to myopic results.
"""

from __future__ import annotations

from ..outputs import writing

import math
from dataclasses import dataclass

import numpy as np

from ..surgery import arguments, calibrations, planning
from ..surgery.operations import default_caps_mm, on_grid, recession_cap_mm
from ..surgery.recession import RECESSION_SEARCH_RANGE_M
from ..units import MM
from . import MAX_STUDY_PDS, SHIPPED_EYES, check_deviations as _check_pds, prepare_outputs, resolve_eyes, write_csv
from ..errors import PineyeError, InputError

DEFAULT_PDS = tuple(float(x) for x in np.arange(10.0, 40.0 + 1e-9, 5.0))
LARGE_ANGLE_PD = 35.0
FILES = ("myopia_recessions.csv", "myopia_large_angle.csv", "myopia.png")


@dataclass(frozen=True)
class MyopiaRow:
    eye: str
    refraction_d: float | None
    axial_length_mm: float
    pd: float
    recession_mm: float | None
    rounded_mm: float | None
    exceeds_cap: bool | None
    residual_at_cap_pd: float | None
    difference_to_emmetropic_mm: float | None
    efficacy_pd_per_mm: float | None
    local_slope_pd_per_mm: float | None
    status: str


@dataclass(frozen=True)
class LargeAngleRow:
    eye: str
    refraction_d: float | None
    pd: float
    recession_mm: float | None  # patient-specific r*
    rounded_mm: float | None  # the plan on the 0.5 mm grid, capped
    cap_mm: float
    exceeds_cap: bool | None
    residual_at_cap_pd: float | None  # deviation left by recessing the cap
    uncapped_rounded_mm: float | None  # patient-specific r* on the 0.5 mm grid, cap ignored
    residual_uncapped_rounded_pd: float | None
    emmetropic_dose_mm: float | None  # the reference eye's r* (cap ignored)
    residual_with_emmetropic_dose_pd: float | None  # left in this eye by that dose
    status: str


@dataclass(frozen=True)
class MyopiaResult:
    kind: str
    muscle: str
    tone: float
    pds: tuple
    rows: tuple[MyopiaRow, ...]
    large_angle: tuple[LargeAngleRow, ...]

    def recession(self, eye: str, pd: float):
        for r in self.rows:
            if r.eye == eye and abs(r.pd - pd) < 1e-9:
                return r.recession_mm
        raise KeyError((eye, pd))


from ..checks import choice, number  # noqa: E402


def pd_grid(start: float = 10.0, stop: float = 40.0, step: float = 5.0) -> tuple[float, ...]:
    """start, start + step, ..., up to stop (inclusive within round-off), PD; every value a
    deviation in (0, MAX_DEVIATION_PD] and at most ``MAX_STUDY_PDS`` of them."""
    from ..checks import number

    top = arguments.MAX_DEVIATION_PD
    start = number(start, "the PD grid's start", 0.0, top, lo_open=True, unit="PD")
    stop = number(stop, "the PD grid's stop", 0.0, top, lo_open=True, unit="PD")
    step = number(step, "the PD step", 0.0, top, lo_open=True, unit="PD")
    if not stop >= start:
        raise InputError(f"the PD grid must run upward, got {start:g} to {stop:g}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    if n > MAX_STUDY_PDS:
        raise InputError(f"a {step:g} PD step from {start:g} to {stop:g} PD gives {n} "
                         f"deviations; at most {MAX_STUDY_PDS} are allowed")
    return tuple(float(start + k * step) for k in range(n))


def _local_slopes(pds, recs):
    """dD/dr (PD/mm) by differences on the grid; None where a neighbour is missing."""
    out = []
    for k in range(len(pds)):
        lo, hi = max(k - 1, 0), min(k + 1, len(pds) - 1)
        if hi == lo or recs[lo] is None or recs[hi] is None or recs[hi] == recs[lo]:
            out.append(None)
        else:
            out.append((pds[hi] - pds[lo]) / (recs[hi] - recs[lo]))
    return out


def _residual(pm, recession_mm: float, pd: float, kind: str, tone: float, cap: float) -> float:
    """Horizontal deviation (PD) left by ``recession_mm`` in the eye the plan of ``pd``
    explains (the plan's own default pathology), the cap lifted to the dose if it is above."""
    return planning.simulate(recession_mm, pd, kind, patient=pm, tone=tone,
                             cap_mm=max(cap, recession_mm)).after.horizontal_pd


def run_myopia_study(out_dir=None, *, pds=DEFAULT_PDS, eyes=None, kind: str = "exo",
                     large_angle_pd: float = LARGE_ANGLE_PD, tone=None, force: bool = False,
                     cap_mm=None, table=None) -> MyopiaResult:
    """The myopia study (see module docstring); writes its files when ``out_dir`` is given.

    ``eyes``: None (the four shipped eyes) or names/paths (:func:`resolve_eyes`); the first
    eye is the reference for the differences (the emmetropic eye by default). ``table``: the
    clinical table (path or ClinicalTable; bundled by default) drawn as the grey zone."""
    from .clinical import ClinicalTable, load_clinical_table

    table = table if isinstance(table, ClinicalTable) else load_clinical_table(table)
    pds = _check_pds(pds)
    large_angle_pd = _check_pds([large_angle_pd])[0]
    eyes = resolve_eyes(eyes)
    choice(kind, "kind", tuple(arguments.KINDS))
    if out_dir is not None:
        prepare_outputs(out_dir, FILES, force)
    muscle = arguments.KINDS[kind]
    tone = calibrations.default_tone() if tone is None else number(tone, "tone (activation)", 0, 1)
    cap = recession_cap_mm(muscle, cap_mm)
    reference = eyes[0]

    plans = {}
    for eye in eyes:
        pm = arguments.resolve_patient(eye.path)
        for pd in sorted(set(pds) | {large_angle_pd}):
            try:
                plans[eye.label, pd] = planning.plan(pd, kind, patient=pm, tone=tone, cap_mm=cap)
            except PineyeError as exc:
                plans[eye.label, pd] = f"failed: {exc}"

    rows = []
    for eye in eyes:
        pm = arguments.resolve_patient(eye.path)
        axial = 2e3 * float(pm.patient.semi_axes[0])
        recs = [plans[eye.label, pd].recession_mm if not isinstance(plans[eye.label, pd], str)
                else None for pd in pds]
        slopes = _local_slopes(pds, recs)
        for pd, r, slope in zip(pds, recs, slopes):
            p = plans[eye.label, pd]
            ref = plans[reference.label, pd]
            ok = not isinstance(p, str)
            ref_ok = not isinstance(ref, str)
            # the residual at the cap only where the cap binds (r* > cap)
            at_cap = p.residual_at_cap.horizontal_pd if ok and p.exceeds_cap else None
            rows.append(MyopiaRow(
                eye=eye.label, refraction_d=eye.refraction_d, axial_length_mm=axial, pd=pd,
                recession_mm=r, rounded_mm=p.rounded_recession_mm if ok else None,
                exceeds_cap=p.exceeds_cap if ok else None, residual_at_cap_pd=at_cap,
                difference_to_emmetropic_mm=(r - ref.recession_mm) if ok and ref_ok else None,
                efficacy_pd_per_mm=pd / r if ok and r > 0 else None,
                local_slope_pd_per_mm=slope, status="ok" if ok else p))

    large = []
    ref_plan = plans[reference.label, large_angle_pd]
    for eye in eyes:
        pm = arguments.resolve_patient(eye.path)
        p = plans[eye.label, large_angle_pd]
        if isinstance(p, str):
            large.append(LargeAngleRow(eye.label, eye.refraction_d, large_angle_pd, None, None,
                                       cap, None, None, None, None, None, None, p))
            continue
        at_cap = (p.residual_at_cap.horizontal_pd if p.residual_at_cap is not None
                  else _residual(pm, cap, large_angle_pd, kind, tone, cap))
        grid_mm = on_grid(p.recession_mm, RECESSION_SEARCH_RANGE_M[1] / MM)
        grid_residual = _residual(pm, grid_mm, large_angle_pd, kind, tone, cap)
        emm_dose = emm_residual = None
        if not isinstance(ref_plan, str):
            emm_dose = ref_plan.recession_mm
            emm_residual = _residual(pm, emm_dose, large_angle_pd, kind, tone, cap)
        large.append(LargeAngleRow(
            eye=eye.label, refraction_d=eye.refraction_d, pd=large_angle_pd,
            recession_mm=p.recession_mm, rounded_mm=p.rounded_recession_mm, cap_mm=cap,
            exceeds_cap=p.exceeds_cap, residual_at_cap_pd=at_cap,
            uncapped_rounded_mm=grid_mm, residual_uncapped_rounded_pd=grid_residual,
            emmetropic_dose_mm=emm_dose, residual_with_emmetropic_dose_pd=emm_residual,
            status="ok"))
    result = MyopiaResult(kind=kind, muscle=muscle, tone=tone, pds=pds, rows=tuple(rows),
                          large_angle=tuple(large))
    if out_dir is not None:
        write_myopia(result, out_dir, force=force, reference=reference.label, table=table)
    return result


ROW_FIELDS = tuple(MyopiaRow.__dataclass_fields__)
LARGE_FIELDS = tuple(LargeAngleRow.__dataclass_fields__)


def write_myopia(result: MyopiaResult, out_dir, *, force: bool = False,
                 reference: str = SHIPPED_EYES[0].label, table=None) -> dict:
    final = prepare_outputs(out_dir, FILES, force)
    with writing(out_dir, FILES, force) as paths:
        head = [f"pineye myopia study: {result.muscle} recession for "
                f"{'exotropia' if result.kind == 'exo' else 'esotropia'}, tone {result.tone:.6g}",
                "recession_mm = r* (unrounded, also above the cap); difference_to_emmetropic_mm = "
                f"r*(eye) - r*({reference}); efficacy = PD / r*; local slope = dPD/dr on the grid"]
        write_csv(paths["myopia_recessions.csv"], ROW_FIELDS, [r.__dict__ for r in result.rows],
                  comments=head)
        write_csv(paths["myopia_large_angle.csv"], LARGE_FIELDS,
                  [r.__dict__ for r in result.large_angle],
                  comments=head[:1] + ["residual_at_cap_pd: deviation left by recessing the cap; "
                                       "uncapped_rounded_mm: r* on the 0.5 mm grid ignoring the "
                                       "cap; residual_with_emmetropic_dose_pd: left by the "
                                       "emmetropic eye's r* (cap ignored); + = exo"])
        plot_myopia(result, paths["myopia.png"], reference=reference, table=table)
    return final


def plot_myopia(result: MyopiaResult, path, reference: str = SHIPPED_EYES[0].label,
                table=None):
    from . import figures
    from .clinical import intervals, load_clinical_table

    table = load_clinical_table() if table is None else table
    fig, (ax1, ax2) = figures.new_figure(1, 2, size=(10.4, 4.4))
    if result.kind == "exo":
        figures.clinical_band(ax1, intervals(table, "unilateral recession",
                                             result.muscle, result.kind),
                              label="clinical intervals (emmetropic tables)")
    eyes = list(dict.fromkeys(r.eye for r in result.rows))
    for k, eye in enumerate(eyes):
        rows = [r for r in result.rows if r.eye == eye and r.recession_mm is not None]
        c = figures.eye_colour(k)
        ax1.plot([r.pd for r in rows], [r.recession_mm for r in rows], "o-", ms=3, color=c,
                 label=eye)
        if eye != reference:
            d = [r for r in rows if r.difference_to_emmetropic_mm is not None]
            ax2.plot([r.pd for r in d], [r.difference_to_emmetropic_mm for r in d], "o-", ms=3,
                     color=c, label=eye)
    figures.recession_axes(ax1, f"{result.muscle} r* by eye model",
                           cap_mm=default_caps_mm().get(result.muscle))
    ax1.legend(fontsize=7)
    ax2.axhline(0.0, color="black", linewidth=0.8)
    ax2.set_xlabel("deviation (PD)")
    ax2.set_ylabel(f"r*(eye) - r*({reference}) (mm)")
    ax2.set_title("difference to the emmetropic eye", fontsize=10)
    ax2.grid(True, linewidth=0.3)
    ax2.legend(fontsize=7)
    figures.save_figure(fig, path)
    return path
