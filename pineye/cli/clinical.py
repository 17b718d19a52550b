"""Clinical commands of the ``pineye`` command line: ``plan``, ``simulate``, ``hess``,
``ninegaze`` (alias ``gaze``) and ``procedure``. Registered by :mod:`pineye.cli.run` through
:func:`register`; each command's function returns the text to print."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..records import to_json_text
from .common import add_pathology_flags, format_plan, format_simulation, options_from_args
from ..errors import InputError



def __getattr__(name: str):
    """``PROCEDURE_CHOICES`` (the procedures of :mod:`pineye.surgery.procedures`), loaded on
    first use: listing the commands must not import the model."""
    if name == "PROCEDURE_CHOICES":
        from ..choices import PROCEDURES

        return PROCEDURES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
# The flag of each procedure option (the keyword names of surgery.procedures.plan_procedure).
OPTION_FLAGS = {"recession_mm": "--recession", "fellow_patient": "--fellow-patient",
                "share": "--share", "resect_cap_mm": "--resect-cap", "criterion": "--criterion"}
HESS_FILES = ("hess_preop.png", "hess_postop.png", "hess.json")


# ----------------------------------------------------------------------------- flags


def _two_muscle_flags(parser: argparse.ArgumentParser) -> None:
    """The options of the two-muscle procedures, shared by every command that takes them."""
    parser.add_argument("--fellow-patient", type=Path, metavar="URDF",
                        help="bilateral: the fellow eye's patient file (default: the same model)")
    parser.add_argument("--share", type=float, metavar="FRACTION",
                        help="bilateral: the patient eye's share of the deviation angle "
                        "(default 0.5)")
    parser.add_argument("--resect-cap", type=float, metavar="MM",
                        help="recess-resect: cap on the antagonist's resection (default MR 6 mm)")
    parser.add_argument("--criterion", choices=("incomitance", "equal-dose"),
                        help="recess-resect: how to split the dose (default: least lateral "
                        "incomitance)")


def _procedure_flags(parser: argparse.ArgumentParser, default: str | None = "unilateral",
                     allow_none: bool = False) -> None:
    from ..choices import PROCEDURES

    choices = PROCEDURES + (("none",) if allow_none else ())
    parser.add_argument("--procedure", choices=choices, default=default,
                        required=default is None,
                        help="surgery for the post-operative outputs (default: %(default)s)"
                        + ("; 'none' = pre-operative only" if allow_none else ""))
    parser.add_argument("--recession", type=float, metavar="MM",
                        help="unilateral: recession to simulate, mm of sclera (default: the "
                        "planned recession on the 0.5 mm grid)")
    _two_muscle_flags(parser)


def _common_kwargs(args) -> dict:
    """The keywords every plan-like call takes from the deviation flags: the muscle, the
    patient, the cap and the model's options (one ModelOptions, :func:`options_from_args`)."""
    return dict(muscle=args.muscle, patient=args.patient, cap_mm=args.cap,
                options=options_from_args(args))


def _procedure_kwargs(args) -> dict:
    kw = dict(recession_mm=args.recession, fellow_patient=args.fellow_patient,
              share=args.share, resect_cap_mm=args.resect_cap, criterion=args.criterion)
    return _own_options(kw, args.procedure)


def _own_options(kw: dict, procedure: str) -> dict:
    """The given options (not None) of ``kw``; InputError naming the flag of one that another
    procedure takes (procedures.PROCEDURE_OPTIONS)."""
    from ..surgery.procedures import PROCEDURE_OPTIONS

    given = {k: v for k, v in kw.items() if v is not None}
    own = PROCEDURE_OPTIONS.get(procedure, ())
    for k in given:
        if k not in own:
            raise InputError(f"{OPTION_FLAGS[k]} does not apply to --procedure {procedure}")
    return given


# ----------------------------------------------------------------------------- formatting


def _gaze_label(row, side: str) -> str:
    """e.g. 'right (abd)' for a right eye's right gaze."""
    h = row.gaze_horizontal_deg
    tag = ""
    if h != 0:
        abducting = (h > 0) == (side == "right")
        tag = " abd" if abducting else " add"
    return f"{row.position}{tag}"


def format_nine_gaze(ng) -> str:
    dev = "exotropia" if ng.kind == "exo" else "esotropia"
    other = "left" if ng.side == "right" else "right"
    lines = [
        f"pineye ninegaze: {ng.deviation_pd:g} PD {dev}, patient {ng.patient}",
        f"  charted: {ng.side} eye; fixing: {other} (fellow) eye; gazes at "
        f"{ng.lateral_deg:g} deg horizontal, {ng.vertical_deg:g} deg vertical "
        "(Listing-compatible targets)",
        f"  pathology: {ng.pathology_detail}; force law {ng.force_law}; "
        f"objective {ng.objective}; muscle paths {ng.paths}",
        f"  post-operative: {ng.procedure}" if ng.postop else "  pre-operative only",
        "  deviation: + horizontal = exo, + vertical = charted eye hyper, + torsion = excyclo;"
        " PD = 100 tan(angle)",
        "",
    ]
    head = f"  {'gaze':<16}{'(h, v) deg':>12} | {'H PD':>7} {'H deg':>7} {'V PD':>6} {'T deg':>6}"
    if ng.postop:
        head += f" | {'H PD':>7} {'H deg':>7} {'V PD':>6} {'T deg':>6}"
        lines.append(f"  {'':<16}{'':>12} | {'pre-operative':^29}| {'post-operative':^29}")
    lines.append(head)

    def cells(r):
        return (f"{r.horizontal_pd:+7.2f} {r.horizontal_deg:+7.2f} {r.vertical_pd:+6.2f} "
                f"{r.torsion_deg:+6.2f}")

    post = ng.postop or [None] * len(ng.preop)
    for a, b in zip(ng.preop, post):
        where = f"({a.gaze_horizontal_deg:+.0f}, {a.gaze_vertical_deg:+.0f})"
        line = f"  {_gaze_label(a, ng.side):<16}{where:>12} | {cells(a)}"
        if b is not None:
            line += f" | {cells(b)}"
        lines.append(line)

    lines += [f"  {m}" for m in getattr(ng, "target_misses", [])]

    def grid(rows, title):
        by = {r.position: r for r in rows}
        out = [f"  {title} (horizontal PD as the patient sees the chart, "
               "patient's right on the right):"]
        for row in (("up-left", "up", "up-right"), ("left", "primary", "right"),
                    ("down-left", "down", "down-right")):
            out.append("    " + "  ".join(f"{by[p].horizontal_pd:+7.1f}" for p in row))
        return out

    lines.append("")
    lines += grid(ng.preop, "pre-operative")
    if ng.postop:
        lines += grid(ng.postop, "post-operative")
    if ng.postop_band:
        b = ng.postop_band
        drop = ", ".join(f"{k} {v}" for k, v in b["dropped"].items() if v) or "none"
        lines += ["", f"  post-operative band over {b['draws']} drawn eyes (seed {b['seed']}; "
                  f"{b['n_valid']} used, dropped: {drop}), mean +- 1 SD:",
                  f"  {'gaze':<16} {'H PD':>16} {'V PD':>14} {'T deg':>14}"]
        for row, a in zip(b["rows"], ng.postop):
            lines.append(
                f"  {_gaze_label(a, ng.side):<16} {row['horizontal_mean_pd']:+7.2f} +- "
                f"{row['horizontal_sd_pd']:5.2f} {row['vertical_mean_pd']:+6.2f} +- "
                f"{row['vertical_sd_pd']:4.2f} {row['torsion_mean_deg']:+6.2f} +- "
                f"{row['torsion_sd_deg']:4.2f}")
        lines.append(f"  drawn eyes: {b['distribution']}")
    lines += ["", f"  lateral incomitance, pre-op:  {ng.incomitance_preop.summary()}"]
    if ng.incomitance_postop is not None:
        lines.append(f"  lateral incomitance, post-op: {ng.incomitance_postop.summary()}")
    lines += ["", *(f"  note: {n}" for n in ng.notes)]
    return "\n".join(lines)


def format_hess(chart, written) -> str:
    lines = [f"pineye hess: {chart.charted_eye} eye charted, {chart.fixing_eye} fixing; "
             f"{chart.deviation_pd:g} PD {'exotropia' if chart.kind == 'exo' else 'esotropia'}",
             f"  patient {chart.patient}; post-operative: {chart.procedure}",
             f"  fields: inner {chart.inner_deg:g} deg, outer {chart.outer_deg:g} deg, grid "
             f"{chart.grid_deg:g} deg (Fick angles; x + = patient's right)", "",
             f"  {'target':<18}{'(x, y) deg':>12} | {'pre-op (x, y)':>16} | {'post-op (x, y)':>16}"]
    for p in chart.points:
        post = ("" if p.postop_x_deg is None
                else f"({p.postop_x_deg:+6.1f}, {p.postop_y_deg:+6.1f})")
        lines.append(f"  {p.name:<18}({p.target_x_deg:+4.0f}, {p.target_y_deg:+4.0f}) | "
                     f"({p.preop_x_deg:+6.1f}, {p.preop_y_deg:+6.1f}) | {post}")
    lines += [f"  {n}" for n in chart.notes if n.startswith("target missed")]
    lines += ["", *(f"  wrote {w}" for w in written)]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- commands


def cmd_hess(args) -> str:
    from ..clinical.ninegaze import require_finite
    from ..clinical.hess import hess_chart, plot_hess

    from ..outputs import check_outputs, write_text, writing

    kwargs = _procedure_kwargs(args)
    names = HESS_FILES if args.procedure != "none" else (HESS_FILES[0], HESS_FILES[2])
    check_outputs(args.out, names, args.force)  # refuse before computing anything
    chart = hess_chart(args.deviation, args.kind, procedure=args.procedure,
                       inner_deg=args.inner, outer_deg=args.outer, grid_deg=args.grid,
                       **_common_kwargs(args), **kwargs)
    text = chart.to_json(indent=2)
    require_finite(chart, "Hess chart")
    with writing(args.out, names, args.force) as tmp:  # all or nothing
        plot_hess(chart, tmp[names[0]], ("preop",))
        if chart.has_postop():
            plot_hess(chart, tmp[HESS_FILES[1]], ("postop",))
        write_text(tmp[names[-1]], text + "\n")
    paths = [args.out / n for n in names]
    return text if args.json else format_hess(chart, paths)


def cmd_ninegaze(args) -> str:
    from ..clinical.ninegaze import nine_gaze

    ng = nine_gaze(args.deviation, args.kind, procedure=args.procedure,
                   lateral_deg=args.lateral, vertical_deg=args.vertical,
                   uncertainty=args.uncertainty, draws=args.draws, seed=args.seed,
                   **_common_kwargs(args), **_procedure_kwargs(args))
    return ng.to_json(indent=2) if args.json else format_nine_gaze(ng)


def cmd_procedure(args) -> str:
    from ..clinical.reports import format_procedure_plan
    from ..surgery.procedures import plan_procedure

    result = plan_procedure(args.deviation, args.kind, args.procedure,
                            lateral_deg=args.lateral, **_common_kwargs(args),
                            **_procedure_kwargs(args))
    return result.to_json(indent=2) if args.json else format_procedure_plan(result)


# ----------------------------------------------------------------------------- pineye plan


def cmd_simulate(args) -> str:
    from ..surgery.planning import simulate

    s = simulate(args.recession, args.deviation, args.kind, muscle=args.muscle,
                 patient=args.patient, cap_mm=args.cap, options=options_from_args(args))
    return s.to_json(indent=2) if args.json else format_simulation(s)



def add_plan_procedure_flags(parser: argparse.ArgumentParser) -> None:
    """The flags ``pineye plan`` needs for two-muscle procedures (for pineye.cli to call on
    its plan parser): --procedure, --fellow-patient, --share, --resect-cap, --criterion,
    --lateral."""
    from ..choices import PROCEDURES

    parser.add_argument("--procedure", choices=PROCEDURES, default="unilateral",
                        help="one-muscle recession (default), bilateral recession, or "
                        "recess-resect on one eye")
    _two_muscle_flags(parser)
    parser.add_argument("--lateral", type=float, default=25.0, metavar="DEG",
                        help="gaze angle of the lateral-incomitance measurement (default 25)")
    from .decide import add_decision_flags

    add_decision_flags(parser)


def unilateral_outputs(p, *, lateral_deg: float, patient=None) -> tuple:
    """(incomitance report, JSON dict, text) of a one-muscle results.Plan, as ``pineye
    plan`` prints it: the plan, its lateral incomitance at ``lateral_deg`` (deg) before and
    after the recession on the 0.5 mm grid, and, when the recession exceeds its cap, the
    two-muscle alternatives (bilateral recession, recess-resect) for the same deviation and
    model choices. ``patient`` overrides the plan's patient (a PatientModel held in memory,
    as the web page's)."""
    from ..clinical.ninegaze import incomitance_report
    from ..clinical.reports import format_alternatives
    from ..surgery.procedures import two_muscle_alternatives

    report = incomitance_report(p, lateral_deg=lateral_deg, patient=patient)
    alternatives = (two_muscle_alternatives(p, patient=patient, lateral_deg=lateral_deg)
                    if p.exceeds_cap else [])
    d = p.to_dict()
    d["incomitance"] = report.to_dict()
    d["two_muscle_alternatives"] = [a.to_dict() for a in alternatives]
    text = format_plan(p) + "\n  lateral incomitance: " + report.summary()
    if alternatives:
        text += "\n  two-muscle alternatives:\n" + format_alternatives(alternatives)
    return report, d, text


def plan_command(args) -> str:
    """``pineye plan`` with the clinical additions: --procedure routing, the lateral
    incomitance of every plan, and the two-muscle alternatives of a unilateral plan beyond
    its cap. Works with or without the flags of :func:`add_plan_procedure_flags`."""
    from .decide import prepare

    prepare(args)
    from ..clinical.ninegaze import incomitance_ahead

    # the incomitance's programs compile on the second core while the plan's compile
    ahead = incomitance_ahead(args.patient, options_from_args(args))
    try:
        return _plan_command(args)
    finally:
        ahead.finish()  # never exit while XLA compiles in the thread


def _plan_command(args) -> str:
    from ..surgery.planning import plan
    from ..clinical.reports import format_procedure_plan
    from ..surgery.procedures import plan_procedure
    from .decide import decision_outputs, measured_plan

    procedure = getattr(args, "procedure", None) or "unilateral"
    lateral = getattr(args, "lateral", 25.0)
    extra = dict(fellow_patient=getattr(args, "fellow_patient", None),
                 share=getattr(args, "share", None),
                 resect_cap_mm=getattr(args, "resect_cap", None),
                 criterion=getattr(args, "criterion", None))
    extra = _own_options(extra, procedure)
    if procedure != "unilateral":
        if getattr(args, "_measurements", None) is not None:
            raise InputError("--measurements fits the pathology for the one-muscle plan; "
                             f"--procedure {procedure} plans from one primary deviation "
                             "(give --deviation)")
        r = plan_procedure(args.deviation, args.kind, procedure, lateral_deg=lateral,
                           **_common_kwargs(args),
                           **extra)
        extra_json, extra_text = decision_outputs(args, r)
        if args.json:
            return to_json_text({**r.to_dict(), **extra_json}, indent=2)
        return format_procedure_plan(r) + extra_text
    p = measured_plan(args)  # the plan for the pathology fitted to --measurements, if given
    if p is None:
        p = plan(args.deviation, args.kind, muscle=args.muscle, patient=args.patient,
                 cap_mm=args.cap, options=options_from_args(args))
    _, d, text = unilateral_outputs(p, lateral_deg=lateral)

    extra_json, extra_text = decision_outputs(args, p)
    if args.json:
        d.update(extra_json)
        return to_json_text(d, indent=2)
    if d["two_muscle_alternatives"] and getattr(args, "_measurements", None) is not None:
        text += ("\n  (the two-muscle alternatives explain the measured primary deviation "
                 "alone, not the fitted field)")
    return text + extra_text


#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers), and their aliases
COMMANDS = {
    "plan": "recession (or two-muscle) plan for a measured deviation",
    "simulate": "what-if: deviation left by a given recession",
    "hess": "Hess-Lancaster chart of the patient's eye, pre- and post-operative (PNG)",
    "ninegaze": "deviations in the nine diagnostic gazes, pre- and post-operative",
    "procedure": "plan a one- or two-muscle procedure (unilateral, bilateral, recess-resect) "
                 "with its lateral incomitance",
}
ALIASES = {"ninegaze": ("gaze",)}


def register(subparsers) -> None:
    """Add the clinical sub-commands to pineye's argparse sub-parsers."""
    p = subparsers.add_parser("plan", help=COMMANDS["plan"])
    add_pathology_flags(p)
    add_plan_procedure_flags(p)
    p.set_defaults(func=plan_command)

    p = subparsers.add_parser("simulate", help=COMMANDS["simulate"])
    p.add_argument("--recession", type=float, required=True, metavar="MM")
    add_pathology_flags(p)
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser("hess", help=COMMANDS["hess"])
    add_pathology_flags(p)
    _procedure_flags(p, allow_none=True)
    p.add_argument("--inner", type=float, default=15.0, metavar="DEG",
                   help="inner field, deg (default 15)")
    p.add_argument("--outer", type=float, default=30.0, metavar="DEG",
                   help="outer field, deg (default 30)")
    p.add_argument("--grid", type=float, default=5.0, metavar="DEG",
                   help="chart grid spacing, deg (default 5)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help=f"directory for {', '.join(HESS_FILES)}")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=cmd_hess)

    p = subparsers.add_parser("ninegaze", aliases=list(ALIASES["ninegaze"]),
                              help=COMMANDS["ninegaze"])
    add_pathology_flags(p)
    _procedure_flags(p, allow_none=True)
    p.add_argument("--lateral", type=float, default=25.0, metavar="DEG",
                   help="horizontal gaze angle of the lateral positions (default 25)")
    p.add_argument("--vertical", type=float, metavar="DEG",
                   help="vertical gaze angle (default: the lateral angle)")
    from .decide import add_draw_flags

    add_draw_flags(p, "a +-1 SD band per position of the post-operative table, over the "
                   "drawn eyes of pineye plan --uncertainty")
    p.set_defaults(func=cmd_ninegaze)

    p = subparsers.add_parser("procedure", help=COMMANDS["procedure"])
    add_pathology_flags(p)
    _procedure_flags(p, default=None)
    p.add_argument("--lateral", type=float, default=25.0, metavar="DEG",
                   help="gaze angle of the incomitance measurement (default 25)")
    p.set_defaults(func=cmd_procedure)
