"""The one serialisation of pineye's results: :class:`Record` and :func:`json_safe`.

Every public result type (a frozen dataclass: a :class:`~pineye.surgery.results.Plan`, a
:class:`~pineye.clinical.ninegaze.NineGaze`, a
:class:`~pineye.surgery.fit.MeasurementFit`, ...) derives from :class:`Record`, which gives
it the same two methods:

- ``to_dict()``: the result as plain JSON values, field by field in declaration order:
  nested results become dicts, tuples and arrays become lists, numbers become Python
  ``float``/``int``/``bool``, paths become ``str``. A number that is not finite (NaN or
  infinity: "not available", e.g. a statistic over no valid draw, or the condition number of
  a singular matrix) becomes ``None`` (JSON ``null``), so no NaN reaches an output. A field
  declared with ``metadata={"record": False}`` (an in-memory object kept for the caller,
  such as a plan's case) is left out.
- ``to_json(**kw)``: ``json.dumps(to_dict(), allow_nan=False, **kw)``.

A result whose dictionary adds derived figures or has another shape overrides
:meth:`Record.record_items` (the mapping serialised), never ``to_dict`` itself. The command
line's ``--json`` outputs and the web service print with :func:`to_json_text`, the same
path. Units are those of the result's fields (clinical units at the edge: mm, deg, PD, as
each field's name and docstring say).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from enum import Enum

#: A field left out of ``to_dict`` is declared ``field(..., metadata=NOT_RECORDED)``.
NOT_RECORDED = {"record": False}


def json_safe(value, where: str = "result"):
    """``value`` as plain JSON values (module docstring): dataclasses and mappings -> dict
    (keys as str), sequences and arrays -> list, numbers -> float/int/bool with non-finite
    floats -> None. Any other type is a TypeError naming where it sits (``where``)."""
    if value is None or isinstance(value, (str, bool)):
        return value
    if isinstance(value, Enum):
        return int(value) if isinstance(value, int) else json_safe(value.value, where)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, Record):
        return json_safe(value.record_items(), where)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return json_safe(fields_of(value), where)
    if isinstance(value, dict):
        return {(k if isinstance(k, str) else json.dumps(json_safe(k, where))):
                json_safe(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if hasattr(value, "tolist") and hasattr(value, "dtype"):  # numpy/JAX arrays and scalars
        return json_safe(value.tolist(), where)
    raise TypeError(f"{where}: a {type(value).__name__} is not a JSON value")


def fields_of(obj) -> dict:
    """A dataclass instance's recorded fields (those without ``metadata={"record": False}``)
    as a name -> value dict, in declaration order (values not converted)."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
            if f.metadata.get("record", True)}


def to_json_text(obj, **kw) -> str:
    """``obj`` (a Record, or a dict/list of results and JSON values) as JSON text:
    :func:`json_safe`, then ``json.dumps(..., allow_nan=False, **kw)``."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


class Record:
    """The serialisation of a result dataclass (module docstring): ``to_dict`` and
    ``to_json``, the same for every result type."""

    __slots__ = ()

    def record_items(self) -> dict:
        """The mapping ``to_dict`` serialises: the recorded fields (override to add derived
        figures or to reshape; values are converted by :func:`json_safe`)."""
        return fields_of(self)

    def to_dict(self) -> dict:
        """The result as plain JSON values (module docstring)."""
        return json_safe(self.record_items(), type(self).__name__)

    def to_json(self, **kw) -> str:
        """The result as JSON text (``json.dumps`` keywords, e.g. ``indent=2``)."""
        return json.dumps(self.to_dict(), allow_nan=False, **kw)


__all__ = ["Record", "json_safe", "fields_of", "to_json_text", "NOT_RECORDED"]
