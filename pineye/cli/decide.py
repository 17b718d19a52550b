"""The decision flags of ``pineye plan`` (issue 15): ``--uncertainty [--draws N --seed S
--window MM --plot FILE]`` (each grid option's chance of success over the anatomical spread)
and ``--measurements FILE`` (the pathology fitted to a measured field of gaze)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import options_from_args, output_file

from ..errors import InputError


def add_draw_flags(g, what: str) -> None:
    """--uncertainty (helped by ``what``), --draws N and --seed S on a parser or group."""
    from ..choices import DEFAULT_DRAWS, DEFAULT_SEED

    g.add_argument("--uncertainty", action="store_true", help=what)
    g.add_argument("--draws", type=int, default=DEFAULT_DRAWS, metavar="N",
                   help="drawn eyes for --uncertainty (default %(default)s)")
    g.add_argument("--seed", type=int, default=DEFAULT_SEED, metavar="S",
                   help="random seed for --uncertainty (default %(default)s)")


def add_decision_flags(parser: argparse.ArgumentParser) -> None:
    from ..choices import DEFAULT_WINDOW_MM

    g = parser.add_argument_group("decisions under uncertainty")
    add_draw_flags(g, "each 0.5 mm option's distribution of outcomes over the anatomical "
                   "spread: P(within 5 / 10 PD), over-correction risk, the best option")
    g.add_argument("--window", type=float, default=DEFAULT_WINDOW_MM, metavar="MM",
                   help="candidate doses within this many mm of the nominal option "
                   "(default %(default)s; 0 = the nominal only)")
    g.add_argument("--all-doses", action="store_true",
                   help="every grid dose from 0.5 mm to the cap (instead of --window)")
    g.add_argument("--plot", type=output_file, metavar="PNG",
                   help="write the probability-vs-dose plot of --uncertainty here")
    g.add_argument("--measurements", type=Path, metavar="FILE",
                   help="measured deviations (CSV or JSON: position, horizontal_pd, "
                   "vertical_pd[, torsion_deg, near]); the pathology is fitted to all positions "
                   "and the primary deviation replaces --deviation")
    for action in parser._actions:  # --deviation may come from --measurements
        if action.dest == "deviation":
            action.required = False


def prepare(args) -> None:
    """Check the decision flags before planning; with --measurements the primary
    measurement gives --deviation (and its direction must agree with --exo/--eso)."""
    if getattr(args, "plot", None) is not None and not getattr(args, "uncertainty", False):
        raise InputError("--plot draws the --uncertainty probabilities; give --uncertainty too")
    if getattr(args, "plot", None) is not None:  # the output rule, before any work
        from ..outputs import check_output_file

        check_output_file(args.plot, getattr(args, "force", False), "--plot")
    if getattr(args, "uncertainty", False) and (getattr(args, "share", None) is not None
                                                or getattr(args, "fellow_patient", None)
                                                is not None):
        raise InputError("--uncertainty for a bilateral recession draws both eyes alike (half "
                         "the deviation angle each, the fellow the mirror image): drop --share "
                         "and --fellow-patient")
    meas = getattr(args, "measurements", None)
    if meas is None:
        if args.deviation is None:
            raise InputError("give the deviation: --deviation PD or --measurements FILE")
        return
    if args.deviation is not None:
        raise InputError("give the deviation once: --deviation or --measurements, not both")
    from ..surgery.measurements import read_measurements

    m = read_measurements(meas)
    args._measurements = m
    primary = m.primary.horizontal_pd
    kind = "exo" if primary > 0 else "eso"
    if kind != args.kind:
        raise InputError(f"the primary measurement in {meas} is {primary:+g} PD "
                         f"({kind}tropia) but --{args.kind} was given")
    args.deviation = abs(primary)


def measured_plan(args):
    """With --measurements: the plan for the pathology (--pathology) fitted to the measured
    field (pineye.surgery.fit.plan_measured), kept on ``args`` for
    :func:`decision_outputs`; else None."""
    m = getattr(args, "_measurements", None)
    if m is None:
        return None
    from ..surgery.fit import plan_measured

    mp = plan_measured(m, args.kind, muscle=args.muscle, patient=args.patient,
                       cap_mm=args.cap, options=options_from_args(args))
    args._measured_plan = mp
    return mp.plan


def decision_outputs(args, plan) -> tuple[dict, str]:
    """(JSON additions, text additions) of the decision flags for a plan (a unilateral Plan
    or a two-muscle ProcedurePlan: --uncertainty then covers that procedure's options)."""
    out, text = {}, ""
    mp = getattr(args, "_measured_plan", None)
    if mp is None and getattr(args, "_measurements", None) is not None:
        measured_plan(args)
        mp = args._measured_plan
    if mp is not None:
        from ..clinical.reports import format_fit

        out["measurement_fit"] = mp.fit.to_dict()
        text += "\n" + format_fit(mp.fit)
    if getattr(args, "uncertainty", False):
        from ..clinical.uncertainty import format_uncertainty, plot_uncertainty
        from ..surgery.uncertainty import dose_uncertainty

        procedure = getattr(args, "procedure", None) or "unilateral"
        u = dose_uncertainty(plan.deviation_pd, plan.kind, patient=args.patient,
                             draws=args.draws, seed=args.seed,
                             window_mm=None if args.all_doses else args.window,
                             cap_mm=args.cap, procedure=procedure,
                             options=options_from_args(args),
                             resect_cap_mm=getattr(args, "resect_cap", None),
                             criterion=getattr(args, "criterion", None))
        out["uncertainty"] = u.to_dict()
        text += "\n" + format_uncertainty(u)
        if mp is not None:
            why = ("the uncertainty refits each drawn eye to the measured primary deviation "
                   "alone, not to the fitted field")
            out["uncertainty"]["note"] = why
            text += f"\n    note: {why}"
        if args.plot is not None:
            plot_uncertainty(u, args.plot, getattr(args, "force", False))
            out["uncertainty"]["plot"] = str(args.plot)
            text += f"\n    wrote {args.plot}"
    return out, text
