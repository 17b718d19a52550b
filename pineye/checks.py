"""The checks every layer shares: the output guard (no NaN or infinity reaches a result) and
the boundary validators of user input (numbers, counts, choices, points, paths and the one
safe reader of a user's input file)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import InputError, SolverError
from .records import fields_of


def require_finite(obj, what: str = "result", error: type[Exception] = SolverError):
    """Return ``obj``, or raise ``error`` naming the first NaN or infinite number found in it
    (a float, or nested dicts, lists, tuples, numpy arrays and result dataclasses of them:
    a result is checked in memory, before :mod:`pineye.records` writes a non-finite number
    as null)."""

    def walk(x, where):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{where}.{k}")
        elif isinstance(x, (list, tuple)):
            for i, v in enumerate(x):
                walk(v, f"{where}[{i}]")
        elif dataclasses.is_dataclass(x) and not isinstance(x, type):
            walk(fields_of(x), where)
        elif isinstance(x, np.ndarray) and x.dtype.kind in "fc":
            if not np.all(np.isfinite(x)):
                raise error(f"{what}: {where.lstrip('.')} is not finite")
        elif isinstance(x, (float, np.floating)) and not math.isfinite(float(x)):
            raise error(f"{what}: {where.lstrip('.')} is not finite ({x})")

    walk(obj, "")
    return obj


# ----------------------------------------------------------------------------- input checks
#
# The boundary validators: every public function and command-line flag checks the values a
# user gives with these, so that a bad value raises an InputError naming it and its valid
# range (never a TypeError, OverflowError, IndexError or a numpy error from deep inside).
# Comparisons are written so that NaN fails them (``not lo <= v``).


def _describe(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def number(value, what: str, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, hi_open: bool = False, unit: str = "",
           error: type[Exception] = InputError) -> float:
    """``value`` as a finite float in [lo, hi] (or open ends), else ``error`` naming it.

    Accepted: a real number (int, float, numpy scalar or 0-d array) or a string of a decimal
    number. Refused: bools, complex numbers, arrays, hexadecimal strings, NaN, infinities and
    integers too large for a float. ``unit`` is appended to the numbers of the message."""
    u = f" {unit}" if unit else ""
    rng = _range_text(lo, hi, lo_open, hi_open, u)
    v = None
    if isinstance(value, (bool, np.bool_)):
        v = None
    elif isinstance(value, str):
        s = value.strip()
        if s and len(s) < 64 and not any(c in s.lower() for c in "xjob_"):
            try:
                v = float(s)
            except ValueError:
                v = None
    elif isinstance(value, (int, float, np.integer, np.floating)) or (
            isinstance(value, np.ndarray) and value.ndim == 0
            and value.dtype.kind in "iuf"):
        try:
            v = float(value)
        except (OverflowError, TypeError, ValueError):
            raise error(f"{what} must be a number{rng}, got {_describe(value)} "
                        "(too large)") from None
    if v is None:
        raise error(f"{what} must be a number{rng}, got {_describe(value)}")
    if not math.isfinite(v):
        raise error(f"{what} must be finite{rng}, got {v}")
    if lo is not None and not (v > lo if lo_open else v >= lo):
        raise error(f"{what} must be{rng}, got {v:g}{u}")
    if hi is not None and not (v < hi if hi_open else v <= hi):
        raise error(f"{what} must be{rng}, got {v:g}{u}")
    return v



def check_tone(tone) -> float:
    """The planning tone as a float: an activation in [0, 1] (dimensionless)."""
    return number(tone, "tone (activation)", 0.0, 1.0)


def check_qp_parameters(alpha, tone) -> tuple[float, float]:
    """alpha (the activation QP's regularisation weight, dimensionless against |A a|^2 ~ 1e2
    in N·m normalised: beyond 1e6 the torque balance is ignored altogether, hence
    ``ALPHA_RANGE``) and tone (the activation the regulariser pulls toward, in [0, 1]) as
    floats, or InputError."""
    from .choices import ALPHA_RANGE

    return number(alpha, "alpha (QP regularisation)", *ALPHA_RANGE), check_tone(tone)

def _range_text(lo, hi, lo_open, hi_open, u) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo:g}{u}"
    if lo is None:
        return f" {'<' if hi_open else '<='} {hi:g}{u}"
    if not (lo_open or hi_open):
        return f" between {lo:g} and {hi:g}{u}"
    return (f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{u}")


def optional_number(value, what: str, *args, **kwargs) -> float | None:
    """None, or :func:`number`."""
    return None if value is None else number(value, what, *args, **kwargs)


def count(value, what: str, lo: int = 1, hi: int = 1_000_000,
          error: type[Exception] = InputError) -> int:
    """``value`` as an int in [lo, hi] (an int, or a float/string that is a whole number)."""
    v = number(value, what, lo, hi, error=error)
    if v != int(v):
        raise error(f"{what} must be a whole number in [{lo}, {hi}], got {_describe(value)}")
    return int(v)


def choice(value, what: str, options) -> str:
    """``value`` if it is one of the strings ``options``, else InputError listing them."""
    if not isinstance(value, str) or value not in options:
        raise InputError(f"{what} must be one of {', '.join(map(repr, options))}, "
                         f"got {_describe(value)}")
    return value


_WORDS = {2: "two", 3: "three", 6: "six"}


def vector(value, what: str, n: int, *, lo: float | None = None, hi: float | None = None,
           unit: str = "", names=None) -> np.ndarray:
    """``value`` as a float array of shape (n,), every entry a :func:`number` in range
    (``names``: what each entry is, for the messages)."""
    many = f"{_WORDS.get(n, n)} numbers"
    try:
        ndim = np.ndim(value)
    except Exception:  # ragged nesting
        ndim = -1
    if isinstance(value, (str, bytes, dict, set)) or ndim != 1:
        raise InputError(f"{what} must be {many}, got {_describe(value)}")
    items = list(value)
    if len(items) != n:
        raise InputError(f"{what} must be {many}, got {len(items)}")
    labels = [f"{what}: the {k}" for k in names] if names else [f"{what}[{i}]" for i in range(n)]
    return np.array([number(v, label, lo, hi, unit=unit) for v, label in zip(items, labels)])


def points(value, what: str, *, lo: float | None = None, hi: float | None = None,
           max_rows: int = 10_000, unit: str = "") -> np.ndarray:
    """``value`` as a float array of shape (k, 3), 1 <= k <= max_rows (a single (3,) point
    is one row), every coordinate a :func:`number` in range."""
    try:
        arr = np.array(value, dtype=object)
    except Exception:  # ragged nesting numpy refuses to build
        raise InputError(f"{what} must be points (k, 3), got {_describe(value)}") from None
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or not 1 <= arr.shape[0] <= max_rows:
        raise InputError(f"{what} must be 1 to {max_rows} points of 3 coordinates (k, 3), "
                         f"got shape {arr.shape}")
    return np.array([[number(c, f"{what}[{i}][{j}]", lo, hi, unit=unit)
                      for j, c in enumerate(row)] for i, row in enumerate(arr)])


def text(value, what: str, max_len: int = 200) -> str:
    """A printable string without NUL bytes, at most ``max_len`` characters."""
    if not isinstance(value, str) or "\x00" in value or len(value) > max_len:
        raise InputError(f"{what} must be a string of at most {max_len} characters without "
                         f"NUL bytes, got {_describe(value)}")
    return value


# ----------------------------------------------------------------------------- input files
#
# The input-file rule lives in :mod:`pineye.inputs` (regular files only, size-capped, never
# blocking); its names are re-exported here for the modules that import them from checks.

from .inputs import MAX_INPUT_FILE_BYTES, read_user_file, user_path  # noqa: E402,F401


def rotation(value, what: str = "rotation", tol: float = 1e-6) -> np.ndarray:
    """``value`` as a (3, 3) float rotation matrix (orthonormal within ``tol``, det +1)."""
    try:
        R = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{what} must be a 3 x 3 rotation matrix, got {_describe(value)}") \
            from None
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{what} must be a finite 3 x 3 rotation matrix, got shape {R.shape}")
    if not (np.max(np.abs(R.T @ R - np.eye(3))) <= tol and np.linalg.det(R) > 0):
        raise InputError(f"{what} is not a rotation matrix (R^T R != I or det R != +1)")
    return R
