"""The planning tone and where it comes from: given, read from a calibration file written by
``pineye calibrate``, or the calibration shipped in ``pineye/data/calibration.json``.

The tone (a uniform tonic activation in [0, 1], the lower bound of the activation QP of
:mod:`pineye.solvers.activation`) is the one global plant parameter fitted to clinical data
(:mod:`pineye.studies.calibration`). :func:`resolve_tone` is the one rule: an explicit tone,
else the calibration file's, else the shipped one's; never both.
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from importlib import resources
from pathlib import Path

from ..checks import user_path
from ..errors import InputError
from ..options import ModelOptions
from ..solvers.activation import check_tone


CALIBRATION_FILE = "calibration.json"
MAX_CALIBRATION_BYTES = 1_000_000


def user_calibration_file() -> Path:
    """Where ``pineye calibrate`` writes by default: ``$XDG_CONFIG_HOME/pineye/calibration.json``
    (``~/.config/pineye/calibration.json``). Plans read it only when given it."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "pineye" / CALIBRATION_FILE


def read_calibration(path) -> tuple[float, str]:
    """(tone, source) from a calibration file written by ``pineye calibrate``."""
    from ..inputs import read_user_file

    p = user_path(path, "calibration file")
    text = read_user_file(p, "calibration file", max_bytes=MAX_CALIBRATION_BYTES)
    try:
        record = json.loads(text)
        tone = float(record["tone"])
    except (ValueError, KeyError, TypeError, OverflowError) as exc:
        raise InputError(f"calibration file {p} has no readable 'tone' ({exc})") from None
    if not (0.0 <= tone <= 1.0):
        raise InputError(f"calibration file {p}: tone must be an activation in [0, 1], got {tone}")
    when = record.get("date", "undated") if isinstance(record, dict) else "undated"
    return tone, f"calibration file {p} ({when})"


@lru_cache(maxsize=1)
def shipped_calibration() -> tuple[float, str]:
    """(tone, source) of the calibration shipped in pineye/data/calibration.json (fitted by
    ``pineye calibrate`` to the emmetropic LR intervals; its provenance is in the file)."""
    f = resources.files("pineye.data").joinpath(CALIBRATION_FILE)
    record = json.loads(f.read_text(encoding="utf-8"))
    return float(record["tone"]), f"shipped calibration ({record.get('date', 'undated')})"


def default_tone() -> float:
    """The planning tone of the shipped calibration (pineye/data/calibration.json)."""
    return shipped_calibration()[0]


def resolve_tone(tone=None, calibration=None) -> tuple[float, str]:
    """(tone, source): an explicit ``tone``, else the tone of the ``calibration`` file given,
    else the shipped calibration's. Never both."""
    if tone is not None and calibration is not None:
        raise InputError("give the planning tone once: tone or a calibration file, not both")
    if tone is not None:
        return check_tone(tone), "given"
    if calibration is not None:
        return read_calibration(calibration)
    return shipped_calibration()


def model_keywords(opts: ModelOptions, *, solver: bool = True) -> dict:
    """The options as the keywords of the planning steps (the functions below
    :func:`plan`: ``pulleys``, ``alpha``, ``tone``, ``solver``, ``pathology``,
    ``force_law``, ``objective``, ``paths``), the calibration file read for its tone (None:
    the steps' default, the shipped calibration's). ``solver=False`` leaves the solver
    out (for the steps that solve their QPs in JAX only)."""
    tone = opts.tone if opts.calibration is None else read_calibration(opts.calibration)[0]
    out = dict(pulleys=opts.pulleys, alpha=opts.alpha, tone=tone, pathology=opts.pathology,
               force_law=opts.force_law, objective=opts.objective, paths=opts.paths)
    if solver:
        out["solver"] = opts.solver
    return out
