r"""Assumptions study (issue 14): which modelling choices of the myopic eye decide the dose.

For each modelling choice of the patient generator (:func:`pineye.model.variants.generate_patient`),
one at a time and in the combinations that matter, the myopic eyes (-3, -6, -9 D by default)
are generated, and :func:`pineye.surgery.planning.plan` gives r*(D) (mm of sclera,
unrounded) for LR recession in exotropia and MR recession in esotropia at 10, 15, 25 and
35 PD. Reported: :math:`\Delta r = r^*_{myopic}(D) - r^*_{emmetropic}(D)`, like with like:
the emmetropic eye of a row is generated with the row's options too. Every choice but the
rotation centre is the identity on the emmetropic globe, so rows share one emmetropic plan
per PD and kind unless their emmetropic eye differs (a measured centre of rotation). The clinic's direction is :math:`\Delta r > 0` for both muscles (long eyes need
more mm per PD: Kushner 1989, Woo 1997, Ghali 2017).

The choices (documented in :mod:`pineye.model.variants`):

* ``growth``: ``centre`` (the globe grows about its orbit-fixed centre) or ``posterior``
  (the corneal apex is held, the elongation is posterior);
* ``muscles``: ``reference`` (the emmetropic l_opt) or ``adapted`` (serial-sarcomere
  adaptation: primary-gaze l/l_opt kept);
* ``pulley_position``: ``orbit`` or ``myopic`` (the LR pulley displaced temporocaudally as
  MRI shows in myopic strabismus fixus, scaled with the elongation);
* ``insertions``: ``arc`` or ``scaled``;
* ``rotation_centre``: ``geometric`` (the globe turns about its geometric centre) or
  ``measured`` (about the MRI centre of rotation, 2.2 mm nasal and 0.8 mm posterior of it in
  normal eyes, Clark & Demer 2018, with a derived axial-length slope; in both eyes of the
  difference);
* ``wrapping``: the muscle paths of every eye, ``straight`` or ``wrapped``
  (:mod:`pineye.model.paths`; default: the plant's default).

Patients are pytrees of one structure, so the jitted planning steps compile once for every
eye. Nothing is fitted to myopic results.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ..checks import number
from ..errors import InputError, PineyeError
from ..model.paths import DEFAULT_PATHS, PATHS
from ..outputs import writing
from . import prepare_outputs, write_csv

DEFAULT_PDS = (10.0, 15.0, 25.0, 35.0)
DEFAULT_REFRACTIONS = (-3.0, -6.0, -9.0)
KINDS = ("exo", "eso")
WRAPPINGS = PATHS
FILES = ("assumptions.csv", "assumptions.png")


@dataclass(frozen=True)
class Choice:
    label: str
    options: dict
    note: str = ""
    supported: bool = True


_TODAY = dict(growth="centre", muscles="reference", pulley_position="orbit", insertions="arc")
CHOICES: tuple[Choice, ...] = (
    Choice("former default", dict(_TODAY),
           "centre growth, reference muscles, orbit pulleys, arc insertions"),
    Choice("posterior growth", {**_TODAY, "growth": "posterior"}, "one at a time"),
    Choice("adapted muscles", {**_TODAY, "muscles": "adapted"},
           "one at a time; the new default"),
    Choice("myopic LR pulley", {**_TODAY, "pulley_position": "myopic"}, "one at a time"),
    Choice("scaled insertions", {**_TODAY, "insertions": "scaled"}, "one at a time"),
    Choice("posterior + adapted", {**_TODAY, "growth": "posterior", "muscles": "adapted"},
           "combination"),
    Choice("adapted + myopic LR pulley",
           {**_TODAY, "muscles": "adapted", "pulley_position": "myopic"}, "combination"),
    Choice("adapted + scaled", {**_TODAY, "muscles": "adapted", "insertions": "scaled"},
           "combination"),
    Choice("posterior + adapted + myopic LR pulley",
           {**_TODAY, "growth": "posterior", "muscles": "adapted", "pulley_position": "myopic"},
           "combination"),
    Choice("measured rotation centre", {**_TODAY, "rotation_centre": "measured"},
           "one at a time; emmetropic reference with the measured centre too"),
    Choice("adapted + measured rotation centre",
           {**_TODAY, "muscles": "adapted", "rotation_centre": "measured"},
           "combination with the default; emmetropic reference with the measured centre too"),
)
DEFAULT_CHOICE = "adapted muscles"


@dataclass(frozen=True)
class AssumptionRow:
    choice: str
    growth: str
    muscles: str
    pulley_position: str
    insertions: str
    rotation_centre: str
    wrapping: str
    kind: str
    muscle: str
    refraction_d: float
    pd: float
    recession_mm: float | None
    emmetropic_mm: float | None
    difference_mm: float | None
    status: str


@dataclass(frozen=True)
class AssumptionsResult:
    pds: tuple
    refractions: tuple
    tone: float
    wrapping: str
    rows: tuple[AssumptionRow, ...]
    wall_time_s: float

    def difference(self, choice: str, kind: str, refraction: float, pd: float):
        for r in self.rows:
            if (r.choice == choice and r.kind == kind and r.refraction_d == refraction
                    and abs(r.pd - pd) < 1e-9):
                return r.difference_mm
        raise KeyError((choice, kind, refraction, pd))


def _check_pds(pds):
    from ..surgery.arguments import MAX_DEVIATION_PD

    from ..checks import number

    if isinstance(pds, (str, bytes)) or not hasattr(pds, "__iter__"):
        raise InputError(f"deviations must be a list of PD, got {pds!r}")
    out = tuple(sorted({number(p, "deviation (PD)") for p in pds}))
    if not out:
        raise InputError("no deviations given")
    for p in out:
        if not math.isfinite(p) or not 0 < p <= MAX_DEVIATION_PD:
            raise InputError(f"deviation {p:g} PD must be in (0, {MAX_DEVIATION_PD:g}]")
    return out


def _patient_model(spec):
    from ..model.patient import load_patient_text, to_urdf

    return load_patient_text(to_urdf(spec), where=f"generated patient {spec.name!r}")


def run_assumptions_study(out_dir=None, *, pds=DEFAULT_PDS, refractions=DEFAULT_REFRACTIONS,
                          choices=None, kinds=KINDS, wrapping: str = DEFAULT_PATHS, tone=None,
                          force: bool = False) -> AssumptionsResult:
    """The assumptions study (module docstring); writes its CSV and figure into ``out_dir``.

    ``choices``: labels of :data:`CHOICES` (default: all); ``wrapping``: the muscle paths,
    ``"straight"`` or ``"wrapped"``."""
    from ..model import variants
    from ..surgery import arguments, calibrations, planning

    if not isinstance(wrapping, str) or wrapping not in WRAPPINGS:
        raise InputError(f"wrapping must be one of {', '.join(map(repr, WRAPPINGS))}, "
                         f"got {wrapping!r}")
    pds = _check_pds(pds)
    from ..model.variants import REFRACTION_RANGE_D  # the globe growth law's range

    if isinstance(refractions, (str, bytes)) or not hasattr(refractions, "__iter__"):
        raise InputError(f"refractions must be a list of dioptres, got {refractions!r}")
    refractions = tuple(number(r, "refraction (D)", *REFRACTION_RANGE_D, unit="D")
                        for r in refractions)
    if not refractions or any(r >= 0 for r in refractions):
        raise InputError("refractions must be myopic (negative dioptres)")
    for kind in kinds:
        if kind not in arguments.KINDS:
            raise InputError(f"kind must be 'exo' or 'eso', got {kind!r}")
    by_label = {c.label: c for c in CHOICES}
    if choices is None:
        chosen = CHOICES
    else:
        unknown = [c for c in choices if c not in by_label]
        if unknown:
            raise InputError(f"unknown choice(s) {', '.join(map(repr, unknown))}; choices are "
                             f"{', '.join(map(repr, by_label))}")
        chosen = tuple(by_label[c] for c in choices)
    if out_dir is not None:
        prepare_outputs(out_dir, FILES, force)
    tone = calibrations.default_tone() if tone is None else float(tone)
    t0 = time.perf_counter()

    def r_star(pm, pd, kind):
        try:
            return planning.plan(pd, kind, patient=pm, tone=tone, cap_mm=20.0,
                                 paths=wrapping).recession_mm, "ok"
        except PineyeError as exc:
            return None, f"failed: {exc}"

    references: dict = {}  # emmetropic patient file text -> {(kind, pd): (r*, status)}

    def emmetropic(opts):
        """The row's emmetropic reference: the same options on the emmetropic globe."""
        from ..model.patient import to_urdf

        spec = variants.generate_patient(0.0, **opts)
        key = to_urdf(spec)
        if key not in references:
            emm = _patient_model(spec)
            references[key] = {(k, pd): r_star(emm, pd, k) for k in kinds for pd in pds}
        return references[key]

    rows = []
    for choice in chosen:
        opts = {"rotation_centre": "geometric", **choice.options}
        reference = emmetropic(opts) if choice.supported else {
            (k, pd): (None, "not run") for k in kinds for pd in pds}
        models = {}
        for refraction in refractions:
            if choice.supported:
                try:
                    models[refraction] = _patient_model(
                        variants.generate_patient(refraction, **opts))
                except PineyeError as exc:
                    models[refraction] = f"failed: {exc}"
            else:
                models[refraction] = f"not run: {choice.note}"
        for kind in kinds:
            for refraction in refractions:
                pm = models[refraction]
                for pd in pds:
                    ref, _ = reference[kind, pd]
                    r, status = (None, pm) if isinstance(pm, str) else r_star(pm, pd, kind)
                    rows.append(AssumptionRow(
                        choice=choice.label, growth=opts["growth"], muscles=opts["muscles"],
                        pulley_position=opts["pulley_position"], insertions=opts["insertions"],
                        rotation_centre=opts["rotation_centre"], wrapping=wrapping, kind=kind,
                        muscle=arguments.KINDS[kind], refraction_d=refraction, pd=pd,
                        recession_mm=r, emmetropic_mm=ref,
                        difference_mm=None if r is None or ref is None else r - ref,
                        status=status))
    result = AssumptionsResult(pds=pds, refractions=refractions, tone=tone, wrapping=wrapping,
                               rows=tuple(rows), wall_time_s=time.perf_counter() - t0)
    if out_dir is not None:
        write_assumptions(result, out_dir, force=force)
    return result


ROW_FIELDS = tuple(AssumptionRow.__dataclass_fields__)


def write_assumptions(result: AssumptionsResult, out_dir, *, force: bool = False) -> dict:
    """assumptions.csv and assumptions.png, written atomically (:func:`pineye.outputs.writing`:
    every output checked first, nothing left behind on failure)."""
    final = prepare_outputs(out_dir, FILES, force)
    with writing(out_dir, FILES, force) as paths:
        write_csv(paths["assumptions.csv"], ROW_FIELDS, [r.__dict__ for r in result.rows],
                  comments=[f"pineye study assumptions: tone {result.tone:.6g}, wrapping "
                            f"{result.wrapping}; recession_mm = r* (unrounded, cap ignored)",
                            "difference_mm = r*(myopic eye, this choice) - r*(emmetropic eye, "
                            "this choice: emmetropic_mm); "
                            "> 0 is the clinical direction (long eyes need more mm per PD)"])
        plot_assumptions(result, paths["assumptions.png"])
    return final


def plot_assumptions(result: AssumptionsResult, path, refraction: float | None = None):
    """Difference to the emmetropic eye against PD, one line per choice, LR exo and MR eso."""
    from matplotlib import colormaps

    from . import figures

    refraction = min(result.refractions) if refraction is None else refraction
    kinds = list(dict.fromkeys(r.kind for r in result.rows))
    fig, axes = figures.new_figure(1, len(kinds), size=(5.4 * len(kinds), 4.6))
    axes = axes if len(kinds) > 1 else [axes]
    labels = list(dict.fromkeys(r.choice for r in result.rows))
    for ax, kind in zip(axes, kinds):
        for k, label in enumerate(labels):
            rows = [r for r in result.rows if r.choice == label and r.kind == kind
                    and r.refraction_d == refraction and r.difference_mm is not None]
            if not rows:
                continue
            style = "o-" if label == DEFAULT_CHOICE else "o--"
            ax.plot([r.pd for r in rows], [r.difference_mm for r in rows], style, ms=3,
                    color=colormaps["tab20"](k % 20), linewidth=2.0 if label == DEFAULT_CHOICE else 1.0,
                    label=label)
        ax.axhline(0.0, color="black", linewidth=0.8)
        muscle = "LR" if kind == "exo" else "MR"
        ax.set_title(f"{muscle} recession, {'exo' if kind == 'exo' else 'eso'}tropia: "
                     f"{refraction:+g} D minus emmetropic", fontsize=9)
        ax.set_xlabel("deviation (PD)")
        ax.set_ylabel("r*(myopic) - r*(emmetropic) (mm); > 0 = clinical direction")
        ax.grid(True, linewidth=0.3)
    axes[0].legend(fontsize=6)
    figures.save_figure(fig, path)
    return path


def format_assumptions(result: AssumptionsResult) -> str:
    lines = [f"pineye study assumptions: r*(myopic) - r*(emmetropic), mm (tone "
             f"{result.tone:.6g}, wrapping {result.wrapping}, {result.wall_time_s:.1f} s); "
             "> 0 is the clinical direction"]
    labels = list(dict.fromkeys(r.choice for r in result.rows))
    for refraction in result.refractions:
        for kind in dict.fromkeys(r.kind for r in result.rows):
            muscle = "LR" if kind == "exo" else "MR"
            lines += ["", f"  {muscle} recession, {kind}tropia, {refraction:+g} D"]
            head = "  " + "choice".ljust(40) + "".join(f"{pd:>8g}" for pd in result.pds)
            lines += [head, "  " + "-" * (len(head) - 2)]
            for label in labels:
                cells = []
                for pd in result.pds:
                    d = result.difference(label, kind, refraction, pd)
                    cells.append(f"{d:>+8.2f}" if d is not None else f"{'-':>8}")
                mark = " *" if label == DEFAULT_CHOICE else ""
                lines.append("  " + (label + mark).ljust(40) + "".join(cells))
    lines += ["", "  * the default myopic patient; rows with '-' were not run (see the CSV status)"]
    return "\n".join(lines)


def add_arguments(p) -> None:
    from pathlib import Path

    p.add_argument("--out", type=Path, default=Path("out/assumptions"), metavar="DIR",
                   help="output directory (default: out/assumptions)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--pd", type=float, nargs="+", metavar="PD",
                   help="deviations (default 10 15 25 35)")
    p.add_argument("--refractions", type=float, nargs="+", metavar="D",
                   help="myopic refractions (default -3 -6 -9)")
    p.add_argument("--choice", nargs="+", metavar="LABEL",
                   help="choices to run (default: all): " + "; ".join(c.label for c in CHOICES))
    p.add_argument("--wrapping", choices=WRAPPINGS, default=DEFAULT_PATHS,
                   help="muscle paths: straight or wrapped (default %(default)s)")


def main(args) -> str:
    result = run_assumptions_study(
        args.out, pds=DEFAULT_PDS if args.pd is None else args.pd,
        refractions=DEFAULT_REFRACTIONS if args.refractions is None else args.refractions,
        choices=args.choice, wrapping=args.wrapping, force=args.force)
    return (format_assumptions(result) + "\n\n  wrote: "
            + ", ".join(str(args.out / n) for n in FILES))
