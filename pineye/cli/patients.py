"""Patient commands of the ``pineye`` command line: ``describe`` and ``patient``."""

from __future__ import annotations

from pathlib import Path

from ..records import to_json_text
from .common import output_file


def cmd_describe(args) -> str:
    from ..clinical.describe import describe_patient, format_description
    from ..model.patient import load_patient

    d = describe_patient(load_patient(args.patient), pulleys=args.pulleys)
    return to_json_text(d, indent=2) if args.json else format_description(d)


def _pairs(items, flag: str, n: int) -> dict:
    """``["LR=6.9", "MR=5.5"]`` -> {"LR": 6.9, ...} (n = 1) or {"LR": (0, -1, 0)} (n = 3)."""
    from ..errors import InputError

    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise InputError(f"{flag}: expected MUSCLE=VALUE, got {item!r}")
        try:
            numbers = [float(v) for v in value.split(",")]
        except ValueError:
            raise InputError(f"{flag}: {item!r} is not MUSCLE=number"
                             + ("" if n == 1 else ",number,number (dx,dy,dz mm)")) from None
        if len(numbers) != n:
            raise InputError(f"{flag}: {item!r} needs {n} number{'s' if n > 1 else ''}")
        key = name.strip().upper()
        if key in out:
            raise InputError(f"{flag}: {key} given twice")
        out[key] = numbers[0] if n == 1 else tuple(numbers)
    return out or None


def cmd_patient(args) -> str:
    from ..model import variants

    spec = variants.generate_patient(
        args.refraction,
        axial_length_mm=args.axial_length,
        semi_axes_m=None if args.semi_axes is None else tuple(v * 1e-3 for v in args.semi_axes),
        insertions=args.insertions,
        side=args.side,
        name=args.name,
        growth=args.growth,
        muscles=args.muscles,
        pulley_position=args.pulley_position,
        rotation_centre=args.rotation_centre,
        insertion_mm=_pairs(args.insertion_mm, "--insertion-mm", 1),
        pulley_offsets_mm=_pairs(args.pulley_offset, "--pulley-offset", 3),
    )
    variants.write_patient_file(spec, args.out, force=args.force)
    a = spec.semi_axes_m
    c = spec.globe_centre_m  # the geometric centre seen from the centre of rotation
    lateral = c[2] if spec.side == "right" else -c[2]
    centre = "" if not any(c) else (
        f"; centre of rotation {abs(lateral) * 1e3:.2f} mm "
        f"{'nasal' if lateral > 0 else 'temporal'} and {abs(c[0]) * 1e3:.2f} mm "
        f"{'posterior' if c[0] > 0 else 'anterior'} of the geometric centre (<pineye:globe> "
        f"centre_*_m, x y z: {' '.join(f'{v * 1e3:+.3f}' for v in c)} mm)")
    return (f"wrote {args.out}: {spec.name}, {spec.side} eye, semi-axes "
            f"{a[0] * 1e3:.3f} x {a[1] * 1e3:.3f} x {a[2] * 1e3:.3f} mm "
            f"(axial x vertical x horizontal), insertions carried by rule '{args.insertions}'"
            + centre)



#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers)
COMMANDS = {"describe": "summary of a patient's plant at primary gaze",
            "patient": "write a patient URDF from refraction or biometry"}


def register(sub) -> None:
    """Add describe and patient to pineye's sub-parsers."""
    from ..model.patient import PULLEYS
    from ..model.variants import (DEFAULT_GROWTH, DEFAULT_INSERTION_RULE, DEFAULT_MUSCLES,
                                  DEFAULT_PULLEY_POSITION, DEFAULT_ROTATION_CENTRE, GROWTH_RULES,
                                  INSERTION_RULES, MUSCLE_RULES, PULLEY_RULES, ROTATION_CENTRES)

    p = sub.add_parser("describe", help=COMMANDS["describe"])
    p.add_argument("--patient", type=Path)
    p.add_argument("--pulleys", choices=PULLEYS, default="active")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_describe)

    p = sub.add_parser("patient", help=COMMANDS["patient"])
    p.add_argument("--refraction", type=float, default=0.0, metavar="D",
                   help="spherical equivalent, dioptres (negative = myopia)")
    p.add_argument("--axial-length", type=float, metavar="MM",
                   help="measured axial length (mm) instead of a refraction")
    p.add_argument("--semi-axes", type=float, nargs=3, metavar=("AXIAL", "VERTICAL", "HORIZONTAL"),
                   help="measured globe semi-axes, mm")
    p.add_argument("--insertions", choices=INSERTION_RULES, default=DEFAULT_INSERTION_RULE,
                   help="how insertions move with the sclera (default: arc from the limbus)")
    p.add_argument("--insertion-mm", nargs="+", metavar="MUSCLE=MM",
                   help="measured limbus-to-insertion distances of recti (calipers or OCT), "
                        "e.g. LR=6.9 MR=5.5; each is placed on its meridian at that arc")
    p.add_argument("--pulley-offset", nargs="+", metavar="MUSCLE=DX,DY,DZ",
                   help="pulley offsets measured by MRI, mm (x anterior, y up, z lateral of "
                        "a right eye; mirrored for a left eye), e.g. LR=0,-2,1")
    p.add_argument("--growth", choices=GROWTH_RULES, default=DEFAULT_GROWTH,
                   help="where the globe grows: about its centre (default; exophthalmometry) "
                        "or posterior with the cornea held")
    p.add_argument("--muscles", choices=MUSCLE_RULES, default=DEFAULT_MUSCLES,
                   help="adapted (default): serial-sarcomere adaptation keeps the primary-gaze "
                        "l/l_opt; reference: the emmetropic muscles")
    p.add_argument("--pulley-position", choices=PULLEY_RULES, default=DEFAULT_PULLEY_POSITION,
                   help="orbit (default) or myopic: LR pulley displaced temporocaudally as in "
                        "myopic strabismus fixus")
    p.add_argument("--rotation-centre", choices=ROTATION_CENTRES,
                   default=DEFAULT_ROTATION_CENTRE,
                   help="geometric (default): the globe turns about its centre; measured: "
                        "about the MRI centre of rotation, 2.2 mm nasal and 0.8 mm posterior "
                        "(Clark & Demer 2018; -0.15 mm/mm of axial length posteriorly)")
    p.add_argument("--side", choices=("right", "left"), default="right")
    p.add_argument("--name")
    p.add_argument("--out", type=output_file, required=True,
                   help="the URDF to write (a path ending in a separator names a directory "
                   "and is refused)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=cmd_patient)
