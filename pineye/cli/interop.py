"""``pineye export --osim`` and ``pineye import --osim``: the command-line face of
:mod:`pineye.interop.opensim` (a thin layer: parse, call, report)."""

from __future__ import annotations

from pathlib import Path


def cmd_export(args) -> str:
    import numpy as np

    from ..model.patient import DEFAULT_PATIENT_FILE, load_patient
    from ..interop.opensim import export_osim

    from ..outputs import check_output_file

    src = args.patient or DEFAULT_PATIENT_FILE
    check_output_file(args.osim, args.force, "--osim")  # the output rule, before any work
    pm = load_patient(src, pulleys="fixed")
    if args.activations == "healthy":
        from ..surgery.planning import healthy_activations

        a = np.asarray(healthy_activations(pm).activations)
    else:
        a = np.zeros(6)
    export_osim(pm, args.osim, activations=a, force=args.force)
    return (f"wrote {args.osim}: OpenSim 4.x model of {src} (fixed pulleys, straight paths, "
            f"Millard2012 muscles, UPAT tissue law per coordinate); default activations "
            f"{args.activations}: " + ", ".join(f"{x:.4f}" for x in a))


def cmd_import(args) -> str:
    from ..interop.opensim import import_osim

    import_osim(args.osim, args.out, side=args.side, name=args.name,
                active_pulleys=args.active_pulleys, force=args.force)
    return (f"wrote {args.out}: pineye patient from {args.osim} ({args.side} eye, "
            f"{'active (Demer)' if args.active_pulleys else 'fixed'} pulleys)")


#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers)
COMMANDS = {"export": "write a patient as an OpenSim 4.x model",
            "import": "make a pineye patient from a UPAT-style OpenSim eye"}


def register(subparsers) -> None:
    """Register ``export`` and ``import`` on the pineye command line."""
    p = subparsers.add_parser("export", help=COMMANDS["export"])
    p.add_argument("--osim", type=Path, required=True, metavar="FILE", help="the .osim to write")
    p.add_argument("--patient", type=Path, help="patient URDF (default: the bundled emmetropic eye)")
    p.add_argument("--activations", choices=("healthy", "zero"), default="healthy",
                   help="default activations in the model: a_healthy holding primary gaze with "
                   "fixed pulleys (default), or zero")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("import", help=COMMANDS["import"])
    p.add_argument("--osim", type=Path, required=True, metavar="FILE")
    p.add_argument("--out", type=Path, required=True, metavar="PATIENT.urdf")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--name")
    p.add_argument("--active-pulleys", action="store_true",
                   help="add pineye's Demer pulley rule (the source's pulleys are fixed)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_import)

