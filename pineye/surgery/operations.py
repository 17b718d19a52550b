"""Operations on muscles and the limits surgeons put on them: recessions and resections,
their shipped caps, and the 0.5 mm grid.

**The grid.** Surgeons set recessions and resections on a 0.5 mm grid (callipers read 0.5 mm).
:func:`on_grid` takes the nearest grid value, a value halfway between two grid values going to
the larger one (9.25 -> 9.5, 9.75 -> 10.0: the rule a surgeon applies by hand, not Python's
round-half-to-even), and never beyond the cap (the cap itself floored to the grid).

**Caps.** Recession caps per muscle come from data/surgical_caps.csv, resection caps from
data/resection_caps.csv, each row with its source; both can be overridden per call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..arrays import device_array

from ..datafiles import bundled_rows
from ..errors import InputError
from ..records import Record
from ..model.patient import MUSCLES, Patient
from ..units import MM
from .kernels import jit_recessed, jit_resected
from .recession import RECESSION_SEARCH_RANGE_M

GRID_MM = 0.5
MAX_RESECTION_MM = 12.0  # beyond any published resection; the straight-path model's limit
ACTIONS = ("recession", "resection")


def on_grid(value_mm: float, cap_mm: float) -> float:
    """``value_mm`` on the 0.5 mm surgical grid (halves up), not beyond ``cap_mm`` (mm)."""
    top = math.floor(cap_mm / GRID_MM + 1e-9) * GRID_MM
    return min(math.floor(value_mm / GRID_MM + 0.5 + 1e-12) * GRID_MM, top)


@dataclass(frozen=True)
class Operation(Record):
    """One operated muscle: ``eye`` "patient" or "fellow", ``muscle`` (one of MUSCLES),
    ``action`` "recession" or "resection", ``amount_mm`` of sclera (recession) or of
    muscle-tendon (resection)."""

    eye: str
    muscle: str
    action: str
    amount_mm: float


def operated_patient(patient: Patient, operations) -> Patient:
    """The patient pytree after the operations (recessions along the sclera, resections)."""
    for op in operations:
        if op.action not in ACTIONS:
            raise InputError(f"unknown operation {op.action!r} (recession or resection)")
        if op.muscle not in MUSCLES:
            raise InputError(f"unknown muscle {op.muscle!r}; muscles are {', '.join(MUSCLES)}")
        mask = device_array(np.eye(6)[MUSCLES.index(op.muscle)])
        amount = device_array(float(op.amount_mm) * MM)
        kernel = jit_recessed if op.action == "recession" else jit_resected
        patient = kernel(patient, mask, amount)
    return patient


@lru_cache(maxsize=1)
def default_caps_mm() -> dict[str, float]:
    """Per-muscle recession caps (mm) from data/surgical_caps.csv."""
    return {r["muscle"]: float(r["max_recession_mm"]) for r in bundled_rows("surgical_caps.csv")}


@lru_cache(maxsize=1)
def default_resection_caps_mm() -> dict[str, float]:
    """Per-muscle resection caps (mm) from data/resection_caps.csv."""
    return {r["muscle"]: float(r["max_resection_mm"]) for r in bundled_rows("resection_caps.csv")}


def _checked_cap(cap_mm, what: str, lo: float, hi: float) -> float:
    from ..checks import number

    return number(cap_mm, what, lo, hi, unit="mm")


def recession_cap_mm(muscle: str, cap_mm=None) -> float:
    """The recession cap of ``muscle`` (mm): ``cap_mm`` checked, or the shipped default."""
    if cap_mm is None:
        caps = default_caps_mm()
        if muscle not in caps:
            raise InputError(f"no default {muscle} recession cap is shipped (data/surgical_caps"
                             f".csv has {', '.join(caps)}); give one (cap_mm / --cap)")
        return caps[muscle]
    return _checked_cap(cap_mm, "cap", GRID_MM, RECESSION_SEARCH_RANGE_M[1] / MM)


def resection_cap_mm(muscle: str, cap_mm=None) -> float:
    """The resection cap of ``muscle`` (mm): ``cap_mm`` checked, or the shipped default."""
    if cap_mm is None:
        caps = default_resection_caps_mm()
        if muscle not in caps:
            raise InputError(
                f"no default {muscle} resection cap is shipped (data/resection_caps.csv has "
                f"{', '.join(caps)}); give one explicitly (resect_cap_mm / --resect-cap)")
        return caps[muscle]
    return _checked_cap(cap_mm, "resection cap", GRID_MM, MAX_RESECTION_MM)
