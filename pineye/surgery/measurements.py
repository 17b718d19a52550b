"""Measured deviations as input: a prism-cover-test table read from CSV or JSON and checked.

A measurement file gives, per gaze position, the horizontal deviation (PD, + = exo), the
vertical deviation (PD, + = the charted eye hyper; optional: an empty cell is not measured and not
fitted), optionally the torsion (deg, + = excyclo)
and optionally a flag ``near`` (a near measurement of that position). Positions are the nine
diagnostic ones of :func:`pineye.solvers.versions.nine_gaze_positions` (``primary``,
``right``, ``left``, ``up``, ``down``, ``up-right``, ``up-left``, ``down-right``,
``down-left``; right/left are the patient's, head-referenced), each at most once at distance;
the primary one is required. The lateral and vertical gaze angles of the table (deg, default
25) may be given in JSON as ``lateral_deg`` / ``vertical_deg`` or in CSV as comment lines
``# lateral_deg: 25``.

CSV::

    position,horizontal_pd,vertical_pd,torsion_deg,near
    primary,25,0,,
    right,30,0,,

JSON: ``{"lateral_deg": 25, "measurements": [{"position": "primary", "horizontal_pd": 25,
"vertical_pd": 0}, ...]}`` (or the bare list).

Checks: an unknown position, a position twice, no primary, a value that is not a finite
number, or beyond the range a prism cover test measures (|PD| <= 100, |torsion| <= 45 deg)
raise :class:`~pineye.errors.InputError` naming the row and the value.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..records import Record

POSITIONS = ("primary", "right", "left", "up", "down", "up-right", "up-left", "down-right",
             "down-left")
MAX_PD = 100.0  # 45 deg
MAX_TORSION_DEG = 45.0
MAX_FILE_BYTES = 1_000_000
DEFAULT_GAZE_DEG = 25.0


@dataclass(frozen=True)
class Measurement(Record):
    """One measured gaze position: ``position`` (one of POSITIONS), ``horizontal_pd`` (PD,
    + = exo), ``vertical_pd`` (PD, + = the charted eye hyper; None = not measured, not
    fitted), ``torsion_deg`` (deg, + = excyclo; None = not measured), ``near`` (a near
    measurement: kept, not fitted by the static model)."""

    position: str
    horizontal_pd: float  # + = exo
    vertical_pd: float | None  # + = charted eye hyper; None = not measured (not fitted)
    torsion_deg: float | None = None  # + = excyclo
    near: bool = False


@dataclass(frozen=True)
class Measurements(Record):
    """A measured field of gaze (:func:`read_measurements`): ``rows``, the
    :class:`Measurement` of each position, primary first; ``lateral_deg``, ``vertical_deg``:
    the gaze angles the side and up/down positions were measured at (deg); ``source``: the
    file read, or "given". ``to_dict``: ``lateral_deg``, ``vertical_deg``, ``source`` and
    ``measurements`` (the rows)."""

    rows: tuple  # Measurement, primary first
    lateral_deg: float = DEFAULT_GAZE_DEG
    vertical_deg: float = DEFAULT_GAZE_DEG
    source: str = "given"

    @property
    def primary(self) -> Measurement:
        return next(r for r in self.rows if r.position == "primary" and not r.near)

    @property
    def distance(self) -> tuple:
        """The distance measurements (the ones the static model fits)."""
        return tuple(r for r in self.rows if not r.near)

    def record_items(self) -> dict:
        return {"lateral_deg": self.lateral_deg, "vertical_deg": self.vertical_deg,
                "source": self.source, "measurements": self.rows}


def _number(value, what: str, limit: float, optional: bool = False):
    if value is None or (isinstance(value, str) and value.strip() == ""):
        if optional:
            return None
        raise InputError(f"{what} is missing")
    if isinstance(value, bool):
        raise InputError(f"{what} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(x) or abs(x) > limit:
        raise InputError(f"{what} must be finite and within +-{limit:g}, got {value!r}")
    return x


def _flag(value, what: str) -> bool:
    if value is None or value == "" or value is False or value == 0:
        return False
    if value is True or value == 1:
        return True
    text = str(value).strip().lower()
    if text in ("yes", "true", "1", "near", "y"):
        return True
    if text in ("no", "false", "0", "distance", "n"):
        return False
    raise InputError(f"{what} must be yes/no (true/false), got {value!r}")


def measurements_from_records(records, *, lateral_deg=DEFAULT_GAZE_DEG, vertical_deg=None,
                              source: str = "given") -> Measurements:
    """Measurements from a list of mappings (keys: position, horizontal_pd, vertical_pd,
    torsion_deg, near), checked (module docstring)."""
    from ..solvers.versions import check_gaze_angle

    if not isinstance(records, (list, tuple)) or not records:
        raise InputError(f"{source}: no measurements (need at least the primary position)")
    rows, seen = [], set()
    for k, rec in enumerate(records, 1):
        if not isinstance(rec, dict):
            raise InputError(f"{source}: measurement {k} is not a record, got {rec!r}")
        unknown = set(rec) - {"position", "horizontal_pd", "vertical_pd", "torsion_deg", "near"}
        if unknown:
            raise InputError(f"{source}: measurement {k} has unknown field(s) "
                             f"{', '.join(sorted(map(str, unknown)))}")
        pos = str(rec.get("position", "")).strip().lower()
        if pos not in POSITIONS:
            raise InputError(f"{source}: measurement {k}: unknown position {rec.get('position')!r}"
                             f"; positions are {', '.join(POSITIONS)}")
        where = f"{source}: {pos}"
        near = _flag(rec.get("near"), f"{where}: near")
        if (pos, near) in seen:
            raise InputError(f"{where}{' (near)' if near else ''} is measured twice")
        seen.add((pos, near))
        rows.append(Measurement(
            pos, _number(rec.get("horizontal_pd"), f"{where}: horizontal_pd (PD)", MAX_PD),
            _number(rec.get("vertical_pd"), f"{where}: vertical_pd (PD)", MAX_PD, True),
            _number(rec.get("torsion_deg"), f"{where}: torsion_deg", MAX_TORSION_DEG, True),
            near))
    if ("primary", False) not in seen:
        raise InputError(f"{source}: the primary position (at distance) is missing")
    lat = check_gaze_angle(lateral_deg, f"{source}: lateral_deg")
    ver = lat if vertical_deg is None else check_gaze_angle(vertical_deg,
                                                            f"{source}: vertical_deg")
    order = {p: i for i, p in enumerate(POSITIONS)}
    rows.sort(key=lambda r: (r.near, order[r.position]))
    if rows[0].horizontal_pd == 0:
        raise InputError(f"{source}: the primary deviation is 0 PD: nothing to plan")
    return Measurements(tuple(rows), lat, ver, source)


def read_measurements(path) -> Measurements:
    """A measurement file (``.json``, else CSV), checked (module docstring)."""
    from ..inputs import read_user_file, user_path

    p = user_path(path, "measurement file")
    text = read_user_file(p, "measurement file", max_bytes=MAX_FILE_BYTES)
    source = str(p)
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise InputError(f"{source} is not valid JSON ({exc})") from None
        if isinstance(data, dict):
            unknown = set(data) - {"measurements", "lateral_deg", "vertical_deg"}
            if unknown:
                raise InputError(f"{source}: unknown key(s) {', '.join(sorted(unknown))}")
            return measurements_from_records(data.get("measurements"),
                                             lateral_deg=data.get("lateral_deg", DEFAULT_GAZE_DEG),
                                             vertical_deg=data.get("vertical_deg"), source=source)
        return measurements_from_records(data, source=source)
    settings, body = {}, []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep and key.strip() in ("lateral_deg", "vertical_deg"):
                settings[key.strip()] = value.strip()
            continue
        if s:
            body.append(line)
    reader = csv.DictReader(io.StringIO("\n".join(body)))
    if reader.fieldnames is None or "position" not in reader.fieldnames:
        raise InputError(f"{source}: a CSV header with 'position', 'horizontal_pd', "
                         "'vertical_pd' is required")
    records = [{k.strip(): v for k, v in r.items() if k is not None and k.strip()}
               for r in reader]
    return measurements_from_records(records, lateral_deg=settings.get("lateral_deg",
                                                                       DEFAULT_GAZE_DEG),
                                     vertical_deg=settings.get("vertical_deg"), source=source)
