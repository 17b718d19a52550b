"""The one serialisation of results (pineye.records) and the result types' documentation:
every public result type is a Record whose docstring names each of its fields."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

import pineye
from pineye.records import NOT_RECORDED, Record, json_safe, to_json_text

#: Public dataclasses that are not results (inputs and models): not serialised as results.
NOT_RESULTS = {"PatientModel", "PatientSpec", "ModelOptions"}


def public_dataclasses():
    out = []
    for name in pineye.__all__:
        obj = getattr(pineye, name)
        if isinstance(obj, type) and dataclasses.is_dataclass(obj) and name not in NOT_RESULTS:
            out.append(obj)
    return out


def test_the_result_types_are_exported():
    names = set(pineye.__all__)
    for name in ("Plan", "Simulation", "ProcedurePlan", "MeasurementFit", "MeasuredPlan",
                 "NineGaze", "HessChart", "IncomitanceReport", "Measurements", "BatchPlan"):
        assert name in names, name


@pytest.mark.parametrize("cls", public_dataclasses(), ids=lambda c: c.__name__)
def test_every_public_result_is_a_documented_record(cls):
    assert issubclass(cls, Record), f"{cls.__name__} does not serialise through Record"
    assert "to_dict" not in vars(cls) and "to_json" not in vars(cls), (
        f"{cls.__name__} writes its own to_dict/to_json (override record_items instead)")
    doc = cls.__doc__ or ""
    missing = [f.name for f in dataclasses.fields(cls) if f"``{f.name}``" not in doc]
    assert not missing, f"{cls.__name__}'s docstring does not state {missing}"


@dataclasses.dataclass(frozen=True)
class _Inner(Record):
    x_mm: float
    when: tuple = ()


@dataclasses.dataclass(frozen=True)
class _Outer(Record):
    inner: _Inner
    values: np.ndarray
    table: dict
    hidden: object = dataclasses.field(default=None, metadata=NOT_RECORDED)


def test_to_dict_is_plain_json_without_nan():
    r = _Outer(_Inner(1.5, (1, 2)), np.array([1.0, np.nan, np.inf]),
               {"a": np.float64(2.0), 3: True, "n": np.int64(4)}, hidden=object())
    d = r.to_dict()
    assert d == {"inner": {"x_mm": 1.5, "when": [1, 2]}, "values": [1.0, None, None],
                 "table": {"a": 2.0, "3": True, "n": 4}}
    assert type(d["table"]["n"]) is int
    text = r.to_json()
    assert json.loads(text) == d and "NaN" not in text and "Infinity" not in text
    assert to_json_text({"r": r, "x": math.nan}) == json.dumps({"r": d, "x": None})


def test_json_safe_names_what_it_cannot_write():
    with pytest.raises(TypeError, match=r"result\.bad: a object is not a JSON value"):
        json_safe({"bad": object()})


def test_require_finite_checks_a_result_in_memory():
    from pineye.checks import require_finite
    from pineye.errors import SolverError

    with pytest.raises(SolverError, match=r"thing: inner\.x_mm is not finite"):
        require_finite(_Outer(_Inner(math.nan), np.zeros(2), {}), "thing")
    with pytest.raises(SolverError, match=r"thing: values is not finite"):
        require_finite(_Outer(_Inner(1.0), np.array([0.0, np.inf]), {}), "thing")
