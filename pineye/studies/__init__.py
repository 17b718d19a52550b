"""Validation and studies: clinical tables, validation against them,
calibration of the planning tone, the myopia study and the univariate sensitivity study.

Modules: :mod:`.clinical` (the clinical tables as data), :mod:`.validation`,
:mod:`.calibration`, :mod:`.myopia`, :mod:`.sensitivity`, :mod:`.assumptions`,
:mod:`.activations`, :mod:`.plantchecks` (published mechanics), :mod:`.comitance` (a
surgery's drift across the field and its mechanism), :mod:`.figures` (matplotlib helpers). Each study returns plain results and writes files only when given an output
directory; nothing here prints (progress bars go through tqdm and can be switched off).

This module holds what the studies share: the shipped eye models and the output rules
(never overwrite without ``force``, never write a NaN).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from ..model.patient import SHIPPED_PATIENTS_DIR
from ..errors import InputError
from ..surgery.arguments import MAX_DEVIATION_PD


@dataclass(frozen=True)
class Eye:
    """An eye model of a study: a label for tables, its refraction (D, None if unknown) and
    the patient file."""

    label: str
    refraction_d: float | None
    path: Path


# The shipped patients (urdf/): emmetropic and the Atchison 2004 myopic variants.
SHIPPED_EYES: tuple[Eye, ...] = (
    Eye("emmetropic", 0.0, SHIPPED_PATIENTS_DIR / "emmetropic.urdf"),
    Eye("-3 D", -3.0, SHIPPED_PATIENTS_DIR / "myopic_-3D.urdf"),
    Eye("-6 D", -6.0, SHIPPED_PATIENTS_DIR / "myopic_-6D.urdf"),
    Eye("-9 D", -9.0, SHIPPED_PATIENTS_DIR / "myopic_-9D.urdf"),
)
_ALIASES = {
    "emmetropic": 0, "0": 0, "0d": 0, "emm": 0,
    "-3": 1, "-3d": 1, "myopic_-3d": 1, "m3": 1,
    "-6": 2, "-6d": 2, "myopic_-6d": 2, "m6": 2,
    "-9": 3, "-9d": 3, "myopic_-9d": 3, "m9": 3,
}


def resolve_eye(eye) -> Eye:
    """An :class:`Eye` from an Eye, a shipped name ("emmetropic", "-9 D", "-9D", "m9",
    "myopic_-9D") or a patient file path (label = file stem, refraction unknown)."""
    if isinstance(eye, Eye):
        return eye
    from ..checks import user_path

    path = user_path(eye, "eye (a shipped eye's name or a patient file)")
    if isinstance(eye, str) and eye.strip().lower().replace(" ", "") in _ALIASES:
        return SHIPPED_EYES[_ALIASES[eye.strip().lower().replace(" ", "")]]
    if path.suffix.lower() == ".urdf" or path.exists():
        if not path.is_file():
            raise InputError(f"patient file {path} does not exist")
        return Eye(path.stem, None, path)
    raise InputError(
        f"unknown eye {eye!r}: give a shipped eye (emmetropic, -3D, -6D, -9D; or m3, m6, m9) "
        "or a patient .urdf file"
    )


def resolve_eyes(eyes) -> tuple[Eye, ...]:
    """Eyes from None (all shipped) or a sequence of names/paths; labels must be unique."""
    if eyes is not None and (isinstance(eyes, (str, bytes, dict)) or not hasattr(eyes, "__iter__")):
        raise InputError(f"eyes must be a sequence of eye names or patient files, got {eyes!r}")
    out = SHIPPED_EYES if eyes is None else tuple(resolve_eye(e) for e in eyes)
    if not out:
        raise InputError("no eye models given")
    labels = [e.label for e in out]
    if len(set(labels)) != len(labels):
        raise InputError(f"eye models given twice: {', '.join(labels)}")
    return out


MAX_STUDY_PDS = 200  # deviations in one study (the default grid has 7)


def check_deviations(pds) -> tuple[float, ...]:
    """Deviations (PD, each in (0, MAX_DEVIATION_PD]) as a sorted tuple of at most
    ``MAX_STUDY_PDS`` distinct values."""
    from ..checks import number

    if isinstance(pds, (str, bytes, dict)) or not hasattr(pds, "__iter__"):
        raise InputError(f"deviations must be a sequence of numbers (PD), got {pds!r}")
    values = list(pds)
    if not values:
        raise InputError("no deviations given")
    if len(values) > MAX_STUDY_PDS:
        raise InputError(f"at most {MAX_STUDY_PDS} deviations per study, got {len(values)}")
    return tuple(sorted({number(p, "deviation", 0.0, MAX_DEVIATION_PD, lo_open=True,
                                unit="PD") for p in values}))


def prepare_outputs(out_dir, names, force: bool = False) -> dict[str, Path]:
    """Paths of the files a study writes into ``out_dir``, every one checked before anything
    is written (:func:`pineye.outputs.check_outputs`: an existing file without ``force``, a
    directory in the way, a symlink pointing outside ``out_dir``). Creates nothing; write
    them with :func:`pineye.outputs.writing`."""
    from ..outputs import check_outputs

    return check_outputs(out_dir, names, force)


def check_finite(value, what: str) -> float:
    """value as a float, or ValueError when it is NaN or infinite (no NaN reaches a file)."""
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{what} is not finite ({v}); refusing to write it")
    return v


def write_csv(path: Path, fieldnames, rows, *, comments=(), force: bool = False) -> Path:
    """Write dict rows as CSV by the output rule (:func:`pineye.outputs.write_text`). None ->
    empty cell; a non-finite float raises InputError.

    ``comments``: lines written first, each prefixed with '# ' (provenance)."""
    clean = []
    for i, row in enumerate(rows):
        out = {}
        for k in fieldnames:
            v = row.get(k)
            if v is None:
                out[k] = ""
            elif isinstance(v, bool):
                out[k] = "yes" if v else "no"
            elif isinstance(v, float):
                out[k] = f"{check_finite(v, f'{path.name} row {i + 1} column {k}'):.10g}"
            else:
                out[k] = v
        clean.append(out)
    buf = io.StringIO()
    for line in comments:
        buf.write(f"# {line}\n")
    w = csv.DictWriter(buf, fieldnames=list(fieldnames), lineterminator="\n")
    w.writeheader()
    w.writerows(clean)
    from ..outputs import write_text

    return write_text(path, buf.getvalue(), force)


def add_model_arguments(parser) -> None:
    """The model choices a study command shares with the plans: activation objective, force
    law, muscle paths, planning tone, and ``--json``."""
    from ..model.forcelaw import FORCE_LAWS
    from ..model.objective import OBJECTIVES
    from ..model.paths import PATHS

    parser.add_argument("--objective", choices=OBJECTIVES, default=None,
                        help="activation objective (default: the patient model's, activation)")
    parser.add_argument("--force-law", choices=FORCE_LAWS, default=None,
                        help="muscle force law (default: the patient model's, lti)")
    parser.add_argument("--paths", choices=PATHS, default=None,
                        help="muscle paths (default: the patient model's, straight)")
    parser.add_argument("--tone", type=float, default=None,
                        help="planning tone (default: the shipped calibration's)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
