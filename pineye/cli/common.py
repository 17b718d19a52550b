"""What every command of the ``pineye`` command line shares: exit codes, the plan and
simulation texts, the flags of a measured deviation."""

from __future__ import annotations

import argparse
from pathlib import Path

EXIT_OK = 0
EXIT_BAD_INPUT = 2  # bad input (an InputError, or argparse's own usage errors)
EXIT_NO_SOLUTION = 3  # the model has no answer (a NoSolutionError)

#: The model-option flags of the plan-like commands (their dests are ModelOptions fields).
MODEL_OPTION_FLAGS = ("pulleys", "calibration", "pathology", "force_law", "objective", "paths")


def options_from_args(args):
    """The :class:`~pineye.options.ModelOptions` of a plan-like command's flags
    (``MODEL_OPTION_FLAGS``; a flag the command lacks keeps the option's default), validated
    once: every plan-like command passes it as ``options=``."""
    from ..options import ModelOptions

    return ModelOptions.from_mapping({k: getattr(args, k, None) for k in MODEL_OPTION_FLAGS})


# ----------------------------------------------------------------------------- formatting


def output_file(text: str) -> Path:
    """The argparse type of a flag that names a file to write: a path, refused when it ends
    in a separator (it names a directory; ``Path`` would silently drop the separator and
    write a file of that name). The output rule (:mod:`pineye.outputs`) checks the rest."""
    import os

    if text.endswith(("/", os.sep)):
        raise argparse.ArgumentTypeError(
            f"{text!r} ends in a path separator: it names a directory, not a file to write")
    return Path(text)


def describe_pathology(p) -> str:
    """One line naming a plan's (or simulation's) pathology."""
    if p.pathology == "comitant":
        vertical = getattr(p, "innervation_vertical_offset_deg", 0.0)
        return (f"comitant (innervational): the eye receives the command for gaze "
                f"{p.innervation_offset_deg:+.2f} deg of abduction"
                + (f", {vertical:+.2f} deg of elevation" if vertical else "")
                + " (horizontal recti; cyclovertical muscles: the command of its own position)")
    what = "overacting" if p.pathology == "overacting" else "paretic"
    return f"{what}: {p.pathology_muscle} maximal force x{p.force_ratio:.3f} explains the deviation"


def format_plan(p) -> str:
    dev = "exotropia" if p.kind == "exo" else "esotropia"
    lines = [
        f"pineye plan: {p.deviation_pd:g} PD {dev}, {p.side} eye, patient {p.patient}",
        f"  pulleys {p.pulleys}; QP {p.qp_solver} (alpha {p.alpha:g}, tone {p.tone:g} from the "
        f"{p.tone_source})",
        "",
        "  healthy activations holding primary gaze: "
        + ", ".join(f"{m} {a:.3f}" for m, a in p.healthy_activations.items()),
        "  pathology: " + describe_pathology(p),
        f"  force law: {p.force_law}; activation objective: {p.objective}",
        f"  muscle paths: {p.paths}",
        "",
        f"  recession of {p.muscle}: {p.recession_mm:.2f} mm along the sclera "
        f"(caliper chord {p.recession_chord_mm:.2f} mm)",
        f"  on the 0.5 mm grid: {p.rounded_recession_mm:.1f} mm -> leaves "
        f"{p.rounded_residual.horizontal_pd:+.2f} PD horizontal "
        "(+ exo / - eso)",
        f"  residual at the exact recession: horizontal {p.residual.horizontal_pd:+.3f} PD, "
        f"vertical {p.residual.vertical_pd:+.3f} PD, torsion {p.residual.torsion_deg:+.3f} deg",
        f"  safety cap {p.cap_mm:g} mm: "
        + (f"EXCEEDED; at the cap {p.residual_at_cap.horizontal_pd:+.2f} PD remain"
           if p.exceeds_cap else "respected"),
    ]
    lines += ["", "  " + p.advice, "",
              "  steps: " + ", ".join(f"{k} {v.iterations} it"
                                      + ("" if v.wall_time_s is None
                                         else f" {v.wall_time_s * 1e3:.1f} ms")
                                      for k, v in p.steps.items())
              + f"; total {p.wall_time_s * 1e3:.1f} ms"]
    return "\n".join(lines)


def format_simulation(s) -> str:
    dev = "exotropia" if s.kind == "exo" else "esotropia"
    return "\n".join([
        f"pineye simulate: {s.recession_mm:g} mm {s.muscle} recession "
        f"(chord {s.recession_chord_mm:.2f} mm) for {s.deviation_pd:g} PD {dev}",
        f"  patient {s.patient}; pathology: {describe_pathology(s)}; force law {s.force_law}; "
        f"objective {s.objective}; muscle paths {s.paths}",
        f"  before: horizontal {s.before.horizontal_pd:+.2f} PD, vertical "
        f"{s.before.vertical_pd:+.2f} PD, torsion {s.before.torsion_deg:+.2f} deg",
        f"  after:  horizontal {s.after.horizontal_pd:+.2f} PD, vertical "
        f"{s.after.vertical_pd:+.2f} PD, torsion {s.after.torsion_deg:+.2f} deg",
        "  (+ horizontal = exo, - = eso)",
    ])


def add_pathology_flags(parser: argparse.ArgumentParser, deviation_required: bool = True) -> None:
    from ..choices import DEFAULT_PATHOLOGY, FORCE_LAWS, OBJECTIVES, PATHOLOGIES, PATHS, PULLEYS

    parser.add_argument("--deviation", type=float, required=deviation_required,
                        metavar="PD", help="measured primary-gaze deviation, prism dioptres (> 0)")
    kind = parser.add_mutually_exclusive_group(required=True)
    kind.add_argument("--exo", dest="kind", action="store_const", const="exo",
                      help="exotropia (the eye rests abducted): LR")
    kind.add_argument("--eso", dest="kind", action="store_const", const="eso",
                      help="esotropia (the eye rests adducted): MR")
    parser.add_argument("--muscle", help="muscle to fit and operate (default LR for --exo, "
                        "MR for --eso)")
    parser.add_argument("--patient", type=Path, help="patient URDF (default: the bundled "
                        "emmetropic eye)")
    parser.add_argument("--cap", type=float, metavar="MM",
                        help="safety cap on the recession, mm (default per muscle: LR 10, MR 6.5)")
    parser.add_argument("--pulleys", choices=PULLEYS, default="active")
    parser.add_argument("--pathology", choices=PATHOLOGIES, default=DEFAULT_PATHOLOGY,
                        help="what explains the deviation: comitant (default; innervational: "
                        "the eye receives the command for gaze + deviation), overacting (the "
                        "operated muscle's F_max scaled up) or paretic (its antagonist's F_max "
                        "scaled down, e.g. an LR palsy for --eso)")
    parser.add_argument("--force-law", choices=FORCE_LAWS, default=None,
                        help="muscle force law: lti (length-tension-innervation, default) or "
                        "hill (Hill/Millard, the seed paper's)")
    parser.add_argument("--objective", choices=OBJECTIVES, default=None,
                        help="activation objective of the QP: activation (a uniform tone "
                        "target, default) or recruitment (the tone target graded in eye "
                        "position as motoneurons are recruited; pineye.model.objective)")
    parser.add_argument("--paths", choices=PATHS, default=None,
                        help="muscle paths: straight pulley -> insertion (the seed paper's) or "
                        "wrapped on the globe where the straight segment would cut it "
                        "(default: the patient model's)")
    parser.add_argument("--calibration", type=Path, metavar="FILE",
                        help="planning tone from a calibration file of `pineye calibrate` "
                        "(default: the shipped calibration)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
