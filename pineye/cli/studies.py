"""Command-line layer of the studies: ``pineye validate``, ``pineye calibrate`` and
``pineye study {myopia, sensitivity, activations, ...}``.

``register(subparsers)`` is called by :func:`pineye.cli.build_parser`. Each command's func
returns the text to print; the studies themselves never print (tqdm progress bars aside).
Files are written under ``--out DIR`` and never overwritten without ``--force``.
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path

from .common import output_file
from ..errors import InputError

# Study modules of pineye.studies that bring their own CLI: each exposes
# add_arguments(parser) and main(args) -> str. Registered when importable.
STUDY_PLUGINS = {"activations": "activations and muscle forces over the field of gaze",
                 "assumptions": "myopic-eye modelling choices: -3/-6/-9 D minus emmetropic dose",
                 "plantchecks": "plant checks: stiffness, forced duction, Collins' tensions",
                 "comitance": "a surgery's effect across the field: drift and its mechanism"}


def _fmt(value, spec=".2f", empty="-"):
    return empty if value is None else format(value, spec)


def _table(headers, rows) -> list[str]:
    widths = [max(len(str(h)), *(len(str(r[k])) for r in rows)) if rows else len(str(h))
              for k, h in enumerate(headers)]
    line = "  ".join(str(h).rjust(w) for h, w in zip(headers, widths))
    out = ["  " + line, "  " + "-" * len(line)]
    out += ["  " + "  ".join(str(c).rjust(w) for c, w in zip(r, widths)) for r in rows]
    return out


def _files(paths) -> list[str]:
    return ["", "  wrote: " + ", ".join(str(p) for p in paths.values())] if paths else []


def _check_positive(value: float, flag: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{flag} must be a positive number, got {value}")
    return value


# ----------------------------------------------------------------------------- validate


def format_validation(result) -> str:
    lines = [f"pineye validate: patient {result.patient}, tone {result.tone:.6g}, activation "
             f"objective {result.objective}",
             f"  table {result.table}",
             "  error = distance of the predicted r* to the clinical interval (0 inside), mm", ""]
    for kind, title in (("exo", "exotropia, unilateral LR recession"),
                        ("eso", "esotropia, unilateral MR recession")):
        rows = [r for r in result.rows if r.kind == kind and r.scored]
        if not rows:
            continue
        lines.append(f"  {title} (scored)")
        lines += _table(("PD", "interval mm", "r* mm", "error mm", "status", "interval"),
                        [(f"{r.pd_clinical:g}", f"[{r.min_mm:g}, {r.max_mm:g}]",
                          _fmt(r.predicted_mm), _fmt(r.error_mm, ".3f"),
                          "inside" if r.inside else ("outside" if r.inside is False else
                                                     r.status[:40]),
                          r.interval_status) for r in rows])
        s = result.summary[kind]
        lo, hi = result.pd_range
        lines.append(f"  mean error over {lo:g}-{hi:g} PD: "
                     f"{_fmt(s['mean_error_in_range_mm'], '.4f')} mm (n = {s['n_in_range']}); "
                     f"over all scored PD: {_fmt(s['mean_error_all_mm'], '.4f')} mm "
                     f"(n = {s['n_scored']})")
        lines.append("")
    info = [r for r in result.rows if not r.scored]
    if info:
        lines.append("  bilateral tables, for information (not scored): the bilateral dose per "
                     "muscle at D PD vs the unilateral model at D/2 (Hunter: each muscle "
                     "corrects half)")
        lines += _table(("muscle", "D PD", "model PD", "dose mm", "r* mm", "difference mm"),
                        [(r.muscle, f"{r.pd_clinical:g}", f"{r.pd_model:g}", f"{r.min_mm:g}",
                          _fmt(r.predicted_mm),
                          _fmt(None if r.predicted_mm is None else r.predicted_mm - r.min_mm,
                               "+.2f")) for r in info])
    return "\n".join(lines)


def cmd_validate(args) -> str:
    from ..studies.validation import run_validation

    result, paths = run_validation(args.out, table=args.table, patient=args.patient,
                                   tone=args.tone, force=args.force, objective=args.objective)
    return format_validation(result) + "\n".join(_files(paths))


# ----------------------------------------------------------------------------- calibrate


def format_calibration(result, paths, written: bool) -> str:
    b, a = result.before, result.after
    lines = [f"pineye calibrate: fitted parameter '{result.parameter}' (planning tone) on "
             f"{result.patient}",
             f"  table {result.table}; intervals at {', '.join(f'{pd:g}' for pd in result.pds)} "
             "PD (unilateral LR, exotropia)",
             f"  method: {result.method}",
             f"  activation objective: {result.activation_objective}",
             f"  {result.evaluations} objective evaluations", ""]
    from ..studies.clinical import interval_error

    rows = []
    for pd, (lo, hi), rb, ra in zip(result.pds, result.intervals_mm, b.recessions_mm,
                                    a.recessions_mm):
        rows.append((f"{pd:g}", f"[{lo:g}, {hi:g}]", _fmt(rb),
                     _fmt(interval_error(rb, lo, hi), ".3f"), _fmt(ra),
                     _fmt(interval_error(ra, lo, hi), ".3f")))
    lines += _table(("PD", "interval mm", "r* before", "error", "r* after", "error"), rows)
    lines += ["",
              f"  tone: {result.tone_before:g} (uncalibrated) -> {result.tone:.6g}",
              f"  mean interval error: {b.interval_error_mm:.4f} -> {a.interval_error_mm:.4f} mm",
              f"  mean squared distance to the interval midpoints: "
              f"{b.midpoint_objective_mm2:.4f} -> {a.midpoint_objective_mm2:.4f} mm^2",
              f"  objective minimised: {result.objective}"]
    if not result.improves_interval_error:
        lines.append("  note: the fitted tone does not lower the mean interval error")
    if not written:
        lines.append("  (dry run: no calibration file written)")
    return "\n".join(lines + _files(paths))


def cmd_calibrate(args) -> str:
    from ..studies.calibration import GRID_STEP, run_calibration

    result, paths = run_calibration(
        args.report, table=args.table, objective=args.objective,
        calibration_file=args.out, write=not args.dry_run, force=args.force,
        allow_worse=args.allow_worse, activation_objective=args.activation_objective,
        grid_step=GRID_STEP if args.grid_step is None else _check_positive(args.grid_step,
                                                                             "--grid-step"))
    return format_calibration(result, paths, written=not args.dry_run)


# ----------------------------------------------------------------------------- myopia


def format_myopia(result) -> str:
    eyes = list(dict.fromkeys(r.eye for r in result.rows))
    ref = eyes[0]
    dev = "exotropia" if result.kind == "exo" else "esotropia"
    lines = [f"pineye study myopia: {result.muscle} recession for {dev}, tone {result.tone:.6g}",
             "  r* in mm of sclera (unrounded; '>' marks r* above the cap)", ""]
    by = {(r.eye, r.pd): r for r in result.rows}

    def cell(r):
        if r.recession_mm is None:
            return "failed"
        return f"{r.recession_mm:.2f}" + (">" if r.exceeds_cap else "")

    lines.append("  recession r* (mm)")
    lines += _table(("PD", *eyes), [(f"{pd:g}", *(cell(by[e, pd]) for e in eyes))
                                    for pd in result.pds])
    others = eyes[1:]
    if others:
        lines += ["", f"  difference to {ref}: r*(eye) - r*({ref}) (mm)"]
        lines += _table(("PD", *others),
                        [(f"{pd:g}", *(_fmt(by[e, pd].difference_to_emmetropic_mm, "+.2f")
                                       for e in others)) for pd in result.pds])
    lines += ["", "  efficacy PD / r* (PD/mm) | local slope dPD/dr (PD/mm)"]
    lines += _table(("PD", *eyes),
                    [(f"{pd:g}", *(f"{_fmt(by[e, pd].efficacy_pd_per_mm)} | "
                                   f"{_fmt(by[e, pd].local_slope_pd_per_mm)}" for e in eyes))
                     for pd in result.pds])
    lines += ["", f"  large angle: {result.large_angle[0].pd:g} PD {dev}, {result.muscle} "
              f"(cap {result.large_angle[0].cap_mm:g} mm; residual + = exo)"]
    lines += _table(("eye", "r* mm", "exceeds cap", "residual at cap PD",
                     "uncapped 0.5 mm plan", "its residual PD", f"residual with {ref} r* PD"),
                    [(r.eye, _fmt(r.recession_mm), "-" if r.exceeds_cap is None else
                      ("yes" if r.exceeds_cap else "no"), _fmt(r.residual_at_cap_pd, "+.2f"),
                      _fmt(r.uncapped_rounded_mm, ".1f"),
                      _fmt(r.residual_uncapped_rounded_pd, "+.2f"),
                      _fmt(r.residual_with_emmetropic_dose_pd, "+.2f"))
                     for r in result.large_angle])
    from ..studies.clinical import load_clinical_slopes

    slopes = [s for s in load_clinical_slopes() if s.deviation_kind == result.kind]
    if slopes:
        lines += ["", "  published slopes for context (PD/mm; not fitted):"]
        for s in slopes:
            value = (f"{s.slope_min:g}" if s.slope_min == s.slope_max
                     else f"{s.slope_min:g}-{s.slope_max:g}")
            sd = f" +- {s.sd:g}" if s.sd is not None else ""
            lines.append(f"    {value}{sd} ({s.basis}) {s.procedure}, {s.population}: {s.source}")
    return "\n".join(lines)


def _pds_from_grid(args):
    from ..studies.myopia import pd_grid

    return pd_grid(args.pd_min, args.pd_max, _check_positive(args.step, "--step"))


def cmd_myopia(args) -> str:
    from ..studies.myopia import run_myopia_study

    result = run_myopia_study(args.out, pds=_pds_from_grid(args), eyes=args.eyes,
                              kind=args.kind, large_angle_pd=args.large_angle, force=args.force,
                              table=args.table)
    from ..studies.myopia import FILES

    return format_myopia(result) + "\n".join(_files({n: Path(args.out) / n for n in FILES}))


# ----------------------------------------------------------------------------- sensitivity


def format_sensitivity(result) -> str:
    lines = [f"pineye study sensitivity: {result.n_runs} pipeline runs "
             f"({len(result.eyes)} eyes x {1 + 2 * len(result.parameters)} designs x "
             f"{len(result.pds)} PD), {result.n_failed} failed, {result.wall_time_s:.2f} s",
             f"  deviations {', '.join(f'{p:g}' for p in result.pds)} PD; tone {result.tone:.6g}",
             "", f"  tornado at {result.tornado_eye}, {result.tornado_pd:g} PD "
             "(change of r* from nominal, mm; sorted by swing)"]
    lines += _table(("parameter", "-1 SD", "+1 SD", "swing"),
                    [(b.label, _fmt(b.low_delta_mm, "+.3f"), _fmt(b.high_delta_mm, "+.3f"),
                      _fmt(b.swing_mm, ".3f")) for b in result.tornado])
    lines += ["", "  1-SD band (root-sum-square of the six half swings), mm: nominal +- sd"]
    show = [p for p in result.pds if float(p).is_integer() and int(p) % 5 == 0] or list(result.pds)
    by = {(b.eye, b.pd): b for b in result.bands}
    lines += _table(("PD", *result.eyes),
                    [(f"{pd:g}", *(f"{_fmt(by[e, pd].nominal_mm)} +- {_fmt(by[e, pd].sd_rss_mm)}"
                                   for e in result.eyes)) for pd in show])
    if result.n_failed:
        lines += ["", "  failed runs (status column of sensitivity_runs.csv):"]
        for r in [r for r in result.runs if r.status != "ok"][:10]:
            lines.append(f"    {r.eye} {r.parameter} {r.change} {r.pd:g} PD: {r.status}")
    return "\n".join(lines + _files(result.files))


def cmd_sensitivity(args) -> str:
    from ..studies.sensitivity import DEFAULT_PDS, run_sensitivity_study

    pds = DEFAULT_PDS if args.pd is None else args.pd
    result = run_sensitivity_study(args.out, pds=pds, eyes=args.eyes, kind=args.kind,
                                   progress=not args.no_progress, force=args.force,
                                   tornado_eye=args.tornado_eye, tornado_pd=args.tornado_pd,
                                   table=args.table)
    return format_sensitivity(result)


# ----------------------------------------------------------------------------- parsers


def _out_flags(p, default: str):
    p.add_argument("--out", type=Path, default=Path(default), metavar="DIR",
                   help=f"output directory (default: {default})")
    p.add_argument("--force", action="store_true", help="overwrite existing files")


def _table_flag(p):
    p.add_argument("--table", type=Path, metavar="FILE",
                   help="clinical table CSV (default: the bundled data/clinical_intervals.csv; "
                        "same columns)")


def _eyes_flag(p):
    from ..surgery.arguments import KINDS

    p.add_argument("--eyes", nargs="+", metavar="EYE",
                   help="eye models: emmetropic, m3, m6, m9 (the shipped -3/-6/-9 D eyes) or "
                        "patient .urdf files; the first is the reference (default: all four "
                        "shipped eyes)")
    p.add_argument("--kind", choices=tuple(KINDS), default="exo",
                   help="exo: LR recession for exotropia (default); eso: MR for esotropia")


#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers)
COMMANDS = {"validate": "planned recessions against clinical intervals",
            "calibrate": "fit the planning tone to the emmetropic clinical intervals (15-25 PD, LR)",
            "study": "studies: myopia, sensitivity, activations"}


def register(subparsers) -> None:
    from ..model.objective import OBJECTIVES
    from ..studies.calibration import OBJECTIVES as CALIBRATION_OBJECTIVES
    p = subparsers.add_parser("validate", help=COMMANDS["validate"])
    _table_flag(p)
    _out_flags(p, "out/validation")
    p.add_argument("--patient", type=Path, help="patient URDF (default: the bundled "
                   "emmetropic eye, the one the clinical tables describe)")
    p.add_argument("--tone", type=float, help="planning tone (default: the calibrated value "
                   "if data/calibration.json exists, else 0.10)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None,
                   help="activation objective of the QP (default: activation, the uniform "
                   "tone target; pineye.model.objective)")
    p.set_defaults(func=cmd_validate)

    p = subparsers.add_parser("calibrate", help=COMMANDS["calibrate"])
    _table_flag(p)
    p.add_argument("--out", type=output_file, metavar="FILE",
                   help="where to write the calibration (default: "
                        "~/.config/pineye/calibration.json; never the installed package). "
                        "Plans use it when given it: --calibration FILE")
    p.add_argument("--report", type=Path, metavar="DIR", help="also write a report "
                   "(scan CSV, before/after CSV, plot) into DIR")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--objective", choices=CALIBRATION_OBJECTIVES, default="midpoint",
                   help="midpoint: mean squared distance to the interval midpoints (default; "
                        "smooth, unique); interval: the mean interval error itself")
    p.add_argument("--activation-objective", choices=OBJECTIVES,
                   default=None, help="the activation QP's objective the tone is calibrated "
                   "for (default: activation; pineye.model.objective)")
    p.add_argument("--grid-step", type=float, metavar="T", help="tone grid step before the "
                   "bounded Brent search (default 0.01)")
    p.add_argument("--dry-run", action="store_true", help="fit and report, write no "
                   "calibration file")
    p.add_argument("--allow-worse", action="store_true", help="write the calibration even "
                   "if it does not lower the mean interval error")
    p.set_defaults(func=cmd_calibrate)

    study = subparsers.add_parser("study", help=COMMANDS["study"])
    studies = study.add_subparsers(dest="study", required=True, metavar="STUDY")

    p = studies.add_parser("myopia", help="recession vs deviation for emmetropic, -3, -6, "
                           "-9 D eyes; efficacy; the large-angle case")
    _out_flags(p, "out/myopia")
    _table_flag(p)
    _eyes_flag(p)
    p.add_argument("--step", type=float, default=5.0, metavar="PD", help="PD step (default 5)")
    p.add_argument("--pd-min", type=float, default=10.0, metavar="PD", help="default 10")
    p.add_argument("--pd-max", type=float, default=40.0, metavar="PD", help="default 40")
    p.add_argument("--large-angle", type=float, default=35.0, metavar="PD",
                   help="deviation of the large-angle case (default 35)")
    p.set_defaults(func=cmd_myopia)

    p = studies.add_parser("sensitivity", help="univariate +-1 SD sensitivity of the planned "
                           "recession (six parameters, every eye and PD)")
    _out_flags(p, "out/sensitivity")
    _table_flag(p)
    _eyes_flag(p)
    p.add_argument("--pd", type=float, nargs="+", metavar="PD",
                   help="deviations (default 15, 16, ..., 40)")
    p.add_argument("--tornado-eye", default="-9 D", metavar="EYE",
                   help="eye of the tornado plot (default '-9 D')")
    p.add_argument("--tornado-pd", type=float, default=25.0, metavar="PD",
                   help="deviation of the tornado plot (default 25)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sensitivity)

    for name, help_text in STUDY_PLUGINS.items():
        try:
            module = importlib.import_module(f"pineye.studies.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"pineye.studies.{name}":
                raise
            continue
        if not (hasattr(module, "add_arguments") and hasattr(module, "main")):
            continue
        p = studies.add_parser(name, help=help_text)
        module.add_arguments(p)
        p.set_defaults(func=module.main)


__all__ = ["register", "format_validation", "format_calibration", "format_myopia",
           "format_sensitivity"]
