"""``pineye export --osim`` and ``pineye import --osim``: the command-line face of
:mod:`pineye.interop.opensim` (a thin layer: parse, call, report)."""

from __future__ import annotations

from pathlib import Path

from .common import output_file


def cmd_export(args) -> str:
    import numpy as np

    from ..model.patient import DEFAULT_PATIENT_FILE, load_patient
    from ..interop.opensim import export_osim

    from ..outputs import check_output_file

    src = args.patient or DEFAULT_PATIENT_FILE
    check_output_file(args.osim, args.force, "--osim")  # the output rule, before any work
    pm = load_patient(src, pulleys=args.pulleys, paths=args.paths, force_law=args.force_law)
    if args.activations == "healthy":
        from ..surgery.stepwise import healthy_activations

        a = np.asarray(healthy_activations(pm).activations)
    else:
        a = np.zeros(6)
    export_osim(pm, args.osim, activations=a, force=args.force)
    muscles = ("PathSprings (the length-tension-innervation law at these activations)"
               if args.force_law == "lti" else "Millard2012 muscles (the Hill law)")
    pulleys = ("pulleys at their primary-gaze points, pineye's active rule stated in the file"
               if args.pulleys == "active" else "fixed pulleys")
    return (f"wrote {args.osim}: OpenSim 4.x model of {src} ({pulleys}, {args.paths} paths, "
            f"{muscles}, orbital tissue on log R as in pineye); activations "
            f"{args.activations}: " + ", ".join(f"{x:.4f}" for x in a))


def cmd_import(args) -> str:
    from ..interop.opensim import import_osim

    from ..interop.opensim import insertion_offsets

    import_osim(args.osim, args.out, side=args.side, name=args.name,
                active_pulleys=args.active_pulleys, force=args.force,
                project_insertions=args.project_insertions)
    offsets = insertion_offsets(args.osim, args.side)
    moves = ", ".join(f"{m} {d * 1e3:+.3f} mm" for m, d in offsets.items())
    where = (f"insertions projected radially onto the sclera, moved by: {moves}"
             if args.project_insertions else
             f"insertions kept as in the file (radial offset from the sclera: {moves})")
    return (f"wrote {args.out}: pineye patient from {args.osim} ({args.side} eye, "
            f"{'active (Demer)' if args.active_pulleys else 'fixed'} pulleys); {where}")


#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers)
COMMANDS = {"export": "write a patient as an OpenSim 4.x model",
            "import": "make a pineye patient from a UPAT-style OpenSim eye"}


def register(subparsers) -> None:
    """Register ``export`` and ``import`` on the pineye command line."""
    from ..choices import DEFAULT_FORCE_LAW, DEFAULT_PATHS, FORCE_LAWS, PATHS, PULLEYS

    p = subparsers.add_parser("export", help=COMMANDS["export"])
    p.add_argument("--osim", type=output_file, required=True, metavar="FILE", help="the .osim to write")
    p.add_argument("--patient", type=Path, help="patient URDF (default: the bundled emmetropic eye)")
    p.add_argument("--activations", choices=("healthy", "zero"), default="healthy",
                   help="default activations in the model: a_healthy holding primary gaze with "
                   "fixed pulleys (default), or zero")
    p.add_argument("--force-law", choices=FORCE_LAWS, default=DEFAULT_FORCE_LAW,
                   help="lti (default: PathSprings at the model's activations) or hill "
                   "(Millard2012 muscles, what `pineye import --osim` reads)")
    p.add_argument("--pulleys", choices=PULLEYS, default="fixed",
                   help="fixed (default) or active (the file states the rule and holds the "
                   "primary-gaze points; the activations are then the active-pulley eye's)")
    p.add_argument("--paths", choices=PATHS, default=DEFAULT_PATHS,
                   help="muscle paths: straight, or wrapped on the globe (a PathWrap on the "
                   "globe's WrapSphere / WrapEllipsoid)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("import", help=COMMANDS["import"])
    p.add_argument("--osim", type=Path, required=True, metavar="FILE")
    p.add_argument("--out", type=output_file, required=True, metavar="PATIENT.urdf")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--name")
    p.add_argument("--active-pulleys", action="store_true",
                   help="add pineye's Demer pulley rule (the source's pulleys are fixed)")
    p.add_argument("--project-insertions", action="store_true",
                   help="move the insertions radially onto the sclera (default: keep the file's "
                   "points); the output says how far each one moved")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_import)

