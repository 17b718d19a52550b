r"""Clinical dose tables as data, and the interval error of a prediction.

The bundled table is ``pineye/data/clinical_intervals.csv`` (its header documents every
column); a user may bring their own with the same columns. One row is one source at one
deviation: the recession dose (mm of sclera, per muscle or per total mm as ``dose_basis``
says), whether the row is ``published`` or ``derived`` here, and whether the model is scored
against it (``use = validation``) or it is kept for context (``use = reference``).

**Validation intervals.** :func:`intervals` groups the validation rows of one procedure,
muscle and deviation kind by deviation and returns, per PD, the interval
:math:`[r_{min}, r_{max}]` (mm) spanned by them (the hull, when several sources give the same
PD). The error of a predicted recession r is its distance to the interval,

.. math:: e(r) = \max(r_{min} - r,\; 0,\; r - r_{max}) \quad (\text{mm}),

zero inside (:func:`interval_error`).

**What is there.** Unilateral LR recession for exotropia has derived intervals at 15, 20 and
25 PD (the primary validation case). Esotropia data are mostly *bilateral* MR recessions
(Prism Adaptation Study, Hunter); the only unilateral MR points are Hunter's 3.5 mm for
10 PD and Zak's outcome (6 mm corrected 16 PD). The unilateral model is scored against the
unilateral points only; bilateral rows are kept under their own procedure and compared
separately, never mixed into the unilateral score (see :mod:`.validation`).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..datafiles import commented_csv_rows
from ..model.patient import MUSCLES
from ..errors import PineyeError, InputError

CLINICAL_TABLE_FILE = "clinical_intervals.csv"
CLINICAL_SLOPES_FILE = "clinical_slopes.csv"

REQUIRED_COLUMNS = ("procedure", "muscle", "deviation_kind", "pd", "min_mm", "max_mm",
                    "source", "dose_basis", "status")
OPTIONAL_COLUMNS = ("pd_max", "use", "note")
KINDS = ("exo", "eso")
DOSE_BASES = ("per muscle", "per total mm")
STATUSES = ("published", "derived")
USES = ("validation", "reference")
# Recessions beyond 20 mm of sclera, or deviations beyond 100 PD (45 deg), are not
# horizontal-rectus surgery (the same limits as the planner's).
MAX_DOSE_MM = 20.0
MAX_PD = 100.0




@dataclass(frozen=True)
class ClinicalRow:
    procedure: str
    muscle: str
    deviation_kind: str
    pd: float | None
    pd_max: float | None
    min_mm: float | None
    max_mm: float | None
    source: str
    dose_basis: str
    status: str
    use: str
    note: str
    line: int


@dataclass(frozen=True)
class ClinicalTable:
    rows: tuple[ClinicalRow, ...]
    path: str  # where it was read from ("bundled" for the package's table)

    @property
    def sources(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.source for r in self.rows))

    def select(self, procedure=None, muscle=None, kind=None, use=None) -> tuple[ClinicalRow, ...]:
        def ok(r):
            return ((procedure is None or r.procedure == procedure.strip().lower())
                    and (muscle is None or r.muscle == muscle.strip().upper())
                    and (kind is None or r.deviation_kind == kind)
                    and (use is None or r.use == use))

        return tuple(r for r in self.rows if ok(r))


@dataclass(frozen=True)
class ClinicalInterval:
    """The validation interval at one deviation (mm of sclera, per ``dose_basis``)."""

    procedure: str
    muscle: str
    deviation_kind: str
    pd: float
    min_mm: float
    max_mm: float
    dose_basis: str
    status: str  # "derived" if any row it is built from is derived
    sources: tuple[str, ...]

    @property
    def midpoint_mm(self) -> float:
        return 0.5 * (self.min_mm + self.max_mm)


def _number(text: str, what: str, *, allow_empty: bool):
    text = (text or "").strip()
    if not text:
        if allow_empty:
            return None
        raise InputError(f"{what} is empty")
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{what} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{what} = {text!r} is not finite")
    return value


def _choice(text: str, allowed, what: str) -> str:
    value = (text or "").strip().lower()
    if value not in allowed:
        raise InputError(f"{what} = {text!r}; allowed: {', '.join(allowed)}")
    return value


def _parse_row(raw: dict, line: int, where: str) -> ClinicalRow:
    at = f"{where} line {line}"
    procedure = (raw.get("procedure") or "").strip().lower()
    if not procedure:
        raise InputError(f"{at}: procedure is empty")
    muscle = (raw.get("muscle") or "").strip().upper()
    if not isinstance(muscle, str) or muscle not in MUSCLES:
        raise InputError(f"{at}: muscle = {raw.get('muscle')!r} is not one of "
                                 f"{', '.join(MUSCLES)}")
    kind = _choice(raw.get("deviation_kind"), KINDS, f"{at}: deviation_kind")
    use = _choice(raw.get("use") or "validation", USES, f"{at}: use")
    validation = use == "validation"
    pd = _number(raw.get("pd"), f"{at}: pd", allow_empty=not validation)
    pd_max = _number(raw.get("pd_max"), f"{at}: pd_max", allow_empty=True)
    for name, value in (("pd", pd), ("pd_max", pd_max)):
        if value is not None and not 0 < value <= MAX_PD:
            raise InputError(f"{at}: {name} = {value:g} PD must be in (0, {MAX_PD:g}]")
    if pd_max is not None:
        if pd is None:
            raise InputError(f"{at}: pd_max is given but pd (the lower end) is empty")
        if pd_max < pd:
            raise InputError(f"{at}: pd_max = {pd_max:g} is below pd = {pd:g}")
        if validation and pd_max != pd:
            raise InputError(
                f"{at}: a validation row is about one deviation (pd), not the range "
                f"{pd:g}-{pd_max:g} PD; mark it use=reference or give one row per PD")
    lo = _number(raw.get("min_mm"), f"{at}: min_mm", allow_empty=not validation)
    hi = _number(raw.get("max_mm"), f"{at}: max_mm", allow_empty=not validation)
    if lo is None and hi is None:
        raise InputError(f"{at}: min_mm and max_mm are both empty (no dose)")
    for name, value in (("min_mm", lo), ("max_mm", hi)):
        if value is not None and not 0 <= value <= MAX_DOSE_MM:
            raise InputError(f"{at}: {name} = {value:g} mm must be in [0, {MAX_DOSE_MM:g}]")
    if lo is not None and hi is not None and lo > hi:
        raise InputError(f"{at}: min_mm = {lo:g} is above max_mm = {hi:g}")
    source = (raw.get("source") or "").strip()
    if not source:
        raise InputError(f"{at}: source is empty (every dose needs its source)")
    basis = _choice(raw.get("dose_basis"), DOSE_BASES, f"{at}: dose_basis")
    status = _choice(raw.get("status"), STATUSES, f"{at}: status")
    return ClinicalRow(procedure, muscle, kind, pd, pd_max, lo, hi, source, basis, status, use,
                       (raw.get("note") or "").strip(), line)


def parse_clinical_table(text: str, where: str = "clinical table") -> ClinicalTable:
    """Parse and validate a clinical table given as CSV text ('#' lines are comments)."""
    lines = text.splitlines()
    numbered = [(i + 1, ln) for i, ln in enumerate(lines)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise InputError(f"{where} is empty (no header, no rows)")
    reader = csv.reader(io.StringIO("\n".join(ln for _, ln in numbered)))
    try:
        records = list(reader)
    except csv.Error as exc:
        raise InputError(f"{where} is not valid CSV: {exc}") from None
    header = [h.strip().lower() for h in records[0]]
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes:
        raise InputError(f"{where}: column(s) {', '.join(dupes)} given twice")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise InputError(
            f"{where}: missing column(s) {', '.join(missing)}; a clinical table needs "
            f"{', '.join(REQUIRED_COLUMNS)} (optional: {', '.join(OPTIONAL_COLUMNS)})")
    rows = []
    # csv records and the non-comment lines match one to one unless a quoted field spans
    # lines; then the line numbers in messages point at the record's first line.
    line_numbers = [n for n, _ in numbered]
    for k, rec in enumerate(records[1:], start=1):
        line = line_numbers[k] if k < len(line_numbers) else line_numbers[-1]
        if not any(c.strip() for c in rec):
            continue
        if len(rec) != len(header):
            raise InputError(f"{where} line {line}: {len(rec)} fields, the header has "
                                     f"{len(header)}")
        rows.append(_parse_row(dict(zip(header, rec)), line, where))
    if not rows:
        raise InputError(f"{where} has a header but no rows")
    return ClinicalTable(tuple(rows), where)


def load_clinical_table(path=None) -> ClinicalTable:
    """The clinical table at ``path`` (a CSV with the bundled table's columns), or the bundled
    ``data/clinical_intervals.csv`` when None. Raises PineyeError naming the problem."""
    if path is None:
        text = resources.files("pineye.data").joinpath(CLINICAL_TABLE_FILE).read_text()
        return parse_clinical_table(text, f"bundled {CLINICAL_TABLE_FILE}")
    from ..checks import read_user_file, user_path

    path = user_path(path, "clinical table")
    text = read_user_file(path, "clinical table")
    return parse_clinical_table(text, f"clinical table {path}")


def intervals(table: ClinicalTable, procedure: str = "unilateral recession", muscle: str = "LR",
              kind: str = "exo") -> tuple[ClinicalInterval, ...]:
    """Per-PD validation intervals (sorted by PD) of one procedure, muscle and deviation kind.

    Only ``use = validation`` rows count; several at one PD are merged into the hull
    [min of the minima, max of the maxima] (their dose bases must agree). An empty tuple means
    that the table has nothing to score this case against.
    """
    if not isinstance(kind, str) or kind not in KINDS:
        raise InputError(f"kind must be 'exo' or 'eso', got {kind!r}")
    groups: dict[float, list[ClinicalRow]] = {}
    for r in table.select(procedure, muscle, kind, use="validation"):
        groups.setdefault(round(r.pd, 9), []).append(r)
    out = []
    for pd, rows in sorted(groups.items()):
        bases = {r.dose_basis for r in rows}
        if len(bases) > 1:
            raise InputError(
                f"{table.path}: the {procedure} {muscle} rows at {pd:g} PD mix dose bases "
                f"({', '.join(sorted(bases))}); give them per muscle or per total mm, not both")
        out.append(ClinicalInterval(
            procedure=rows[0].procedure, muscle=rows[0].muscle, deviation_kind=kind, pd=pd,
            min_mm=min(r.min_mm for r in rows), max_mm=max(r.max_mm for r in rows),
            dose_basis=rows[0].dose_basis,
            status="derived" if any(r.status == "derived" for r in rows) else "published",
            sources=tuple(dict.fromkeys(r.source for r in rows))))
    return tuple(out)


def interval_error(recession_mm, min_mm, max_mm):
    """Distance (mm) from a predicted recession to [min_mm, max_mm]; 0 inside.

    Works on scalars and arrays; NaN input raises ValueError (a failed prediction has no
    error: the caller records its status instead)."""
    r, lo, hi = (np.asarray(v, dtype=float) for v in (recession_mm, min_mm, max_mm))
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise InputError("interval_error needs finite recessions and bounds")
    if np.any(lo > hi):
        raise InputError("interval_error: a lower bound is above its upper bound")
    e = np.maximum(np.maximum(lo - r, 0.0), r - hi)
    return float(e) if e.ndim == 0 else e


# ----------------------------------------------------------------------------- slopes


@dataclass(frozen=True)
class ClinicalSlope:
    procedure: str
    muscle: str
    deviation_kind: str
    population: str
    slope_min: float
    slope_max: float
    sd: float | None
    basis: str
    source: str
    note: str


def load_clinical_slopes(path=None) -> tuple[ClinicalSlope, ...]:
    """Published dose-response slopes (PD/mm; ``data/clinical_slopes.csv`` by default), for
    context beside the model's efficacy. Never fitted to."""
    if path is None:
        text = resources.files("pineye.data").joinpath(CLINICAL_SLOPES_FILE).read_text()
        where = f"bundled {CLINICAL_SLOPES_FILE}"
    else:
        from ..inputs import read_user_file

        text = read_user_file(path, "slope table")
        where = f"slope table {path}"
    out = []
    for k, raw in enumerate(commented_csv_rows(text), start=1):
        at = f"{where} row {k}"
        lo = _number(raw.get("slope_min"), f"{at}: slope_min", allow_empty=False)
        hi = _number(raw.get("slope_max"), f"{at}: slope_max", allow_empty=False)
        if not 0 < lo <= hi:
            raise InputError(f"{at}: slopes must satisfy 0 < slope_min <= slope_max")
        basis = _choice(raw.get("basis"), DOSE_BASES + ("not stated",), f"{at}: basis")
        out.append(ClinicalSlope(
            procedure=(raw.get("procedure") or "").strip(),
            muscle=(raw.get("muscle") or "").strip(),
            deviation_kind=_choice(raw.get("deviation_kind"), KINDS, f"{at}: deviation_kind"),
            population=(raw.get("population") or "").strip(), slope_min=lo, slope_max=hi,
            sd=_number(raw.get("sd"), f"{at}: sd", allow_empty=True), basis=basis,
            source=(raw.get("source") or "").strip(), note=(raw.get("note") or "").strip()))
    return tuple(out)
