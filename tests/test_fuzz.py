"""Hostile input: every public function (``pineye.__all__``) and every command of the command
line driven with valid, boundary and hostile values, mutated patient and OpenSim files, and
the input and output rules of every file pineye reads or writes (hypothesis, fixed seed).

Oracles, per call: the outcome is a result or the library's own error (a
:class:`~pineye.errors.PineyeError`; anything else is a "foreign exception"); a result holds no
NaN or infinity ("NaN"); a result for an input the library must refuse is "silent wrong", and
so is a result that breaks an invariant (more deviation never needs less recession; a left
eye plans as its mirrored right eye; the arc rule keeps each insertion's limbus arc); an
InputError for valid input that names none of the values the caller gave is a "wrong error";
nothing takes longer than ``PINEYE_FUZZ_TIMEOUT`` seconds ("hang"); no file outside the
requested output changes, no output is replaced without force, no device, FIFO or symlink is
written through or replaced, no temporary file is left ("file outside/overwritten"). The
command line must exit 0, 2 or 3 with one line on standard error and no traceback.

Every fault fails its test (there is no switch that counts instead of failing).

Budget: the default suite runs a fast, seed-fixed subset (``PINEYE_FUZZ_EXAMPLES``, default
200 inputs). The full run: ``PINEYE_FUZZ_FULL=1`` (10,000 inputs; or set
``PINEYE_FUZZ_EXAMPLES``), e.g. ``PINEYE_FUZZ_FULL=1 python benchmarks/fuzz_report.py``,
which prints the table of outcomes per surface (``PINEYE_FUZZ_TALLY=FILE`` only saves the
counts as JSON; it changes no outcome).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import io
import json
import math
import os
import signal
import stat
import tempfile
import traceback
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import pineye
from pineye.cli import main
from pineye.errors import InputError, NoSolutionError, PineyeError
from pineye.model.patient import DEFAULT_PATIENT_FILE, NS

FULL = os.environ.get("PINEYE_FUZZ_FULL", "") not in ("", "0")
BUDGET = int(os.environ.get("PINEYE_FUZZ_EXAMPLES", "10000" if FULL else "200"))
# A "hang" is a call that never returns (a FIFO read, /dev/zero): the bound is generous so
# that a compile on a loaded machine is not taken for one.
CALL_TIMEOUT_S = float(os.environ.get("PINEYE_FUZZ_TIMEOUT", "600"))
TALLY_FILE = os.environ.get("PINEYE_FUZZ_TALLY")
FAULTS = ("foreign exception", "NaN", "hang", "silent wrong", "wrong error",
          "file outside/overwritten")
TALLY: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)

# Shares of the budget per test. The costly surfaces (a plan or a
# compiled solve per input) get small shares; the boundary, file and rule surfaces the large
# ones. The full run spreads its 10,000 inputs more thinly over the costly ones.
SHARES = {"plan": 0.10, "clinical": 0.04, "model": 0.12, "activation": 0.04,
          "patient_file": 0.14, "osim": 0.12, "describe": 0.02, "measurements": 0.06,
          "outputs": 0.12, "inputs": 0.10, "cli": 0.13, "invariants": 0.01}
if FULL:  # the output and input rules' spaces are finite (~120 and ~135 cases): all of them
    SHARES = {"plan": 0.04, "clinical": 0.01, "model": 0.18, "activation": 0.04,
              "patient_file": 0.30, "osim": 0.22, "describe": 0.005, "measurements": 0.10,
              "outputs": 0.06, "inputs": 0.08, "cli": 0.12, "invariants": 0.005}


def fuzz(name, minimum: int = 3):
    return settings(max_examples=max(minimum, int(BUDGET * SHARES[name])), deadline=None,
                    derandomize=True, database=None, suppress_health_check=list(HealthCheck))


# ----------------------------------------------------------------------------- outcomes


class Hang(BaseException):
    """Raised by the alarm of a call that outlives CALL_TIMEOUT_S (BaseException: no
    ``except Exception`` in the library can swallow it)."""


def _alarm(signum, frame):
    raise Hang()


@contextlib.contextmanager
def time_bound(seconds):
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _call(fn, args, kwargs, seconds):
    """fn(*args, **kwargs) under the time bound; ("hang", None) when it outlives it, else
    ("done", result). A late alarm (after the call returned) is absorbed here."""
    try:
        with time_bound(seconds):
            return "done", fn(*args, **kwargs)
    except Hang:
        return "hang", None


def _finite(obj) -> bool:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = obj.to_dict() if hasattr(obj, "to_dict") else dataclasses.asdict(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(_finite(v) for v in obj)
    if isinstance(obj, np.ndarray):
        return obj.dtype.kind not in "fc" or bool(np.all(np.isfinite(obj)))
    if isinstance(obj, (float, np.floating)):
        return math.isfinite(float(obj))
    return True


def record(surface: str, kind: str, what: str, detail: str = "") -> str:
    """Count an outcome; a fault fails the test at once, naming the call."""
    TALLY[surface]["inputs"] += 1
    TALLY[surface][kind] += 1
    if kind not in ("ok", "clear error"):
        pytest.fail(f"{kind} in {surface}: {what[:600]}\n{detail[-2000:]}")
    return kind


class Fault(AssertionError):
    """An oracle's verdict inside a call: ``kind`` is one of FAULTS."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def outcome(what: str, fn, *args, must_refuse: bool | None = None, _surface: str | None = None,
            _given: tuple = (), _timeout: float | None = None, **kwargs) -> str:
    """Call ``fn`` and classify the outcome (module docstring).

    ``must_refuse``: True when the input is known to be invalid (a result is then "silent
    wrong"), False when it is known to be valid (an InputError must then name one of the
    words in ``_given``: the caller's own arguments), None when the oracle does not know."""
    surface = _surface or getattr(fn, "__name__", str(fn))
    try:
        status, result = _call(fn, args, kwargs, _timeout or CALL_TIMEOUT_S)
        if status == "hang":
            return record(surface, "hang", what)
    except Fault as exc:
        return record(surface, exc.kind, what, str(exc))
    except InputError as exc:
        if must_refuse is False and _given and not any(w.lower() in str(exc).lower()
                                                       for w in _given):
            return record(surface, "wrong error", what,
                          f"valid input refused with an error naming none of {_given}: {exc}")
        return record(surface, "clear error", what)
    except PineyeError:
        return record(surface, "clear error", what)
    except Exception:  # noqa: BLE001 - anything else escaping user input is a fault
        return record(surface, "foreign exception", what, traceback.format_exc())
    if not _finite(result):
        return record(surface, "NaN", what, "non-finite number in the result")
    if must_refuse:
        return record(surface, "silent wrong", what, "a result for input that must be refused")
    return record(surface, "ok", what)


def call_repr(fn, args, kwargs) -> str:
    parts = [repr(a)[:80] for a in args] + [f"{k}={v!r}"[:80] for k, v in kwargs.items()]
    return f"{getattr(fn, '__name__', fn)}({', '.join(parts)})"


def _write_tally():
    if TALLY_FILE:  # the counts only: every fault has already failed its test
        Path(TALLY_FILE).write_text(json.dumps(
            {"budget": BUDGET, "full": FULL, "faults": list(FAULTS),
             "surfaces": {k: dict(v) for k, v in sorted(TALLY.items())}}, indent=2) + "\n")


@pytest.fixture(autouse=True)
def _tally_after_each_test():
    yield
    _write_tally()  # after every test, so that a run stopped midway still has its counts


# ----------------------------------------------------------------------------- values

HUGE = 10 ** 400


class Opaque:
    def __repr__(self):
        return "Opaque()"


HOSTILE = [None, True, False, float("nan"), float("inf"), -float("inf"), HUGE, -HUGE,
           2 ** 63, 1e308, -1e308, 5e-324, 0, -0.0, -1, 1j, complex(20, 1), [20.0], [], (1, 2),
           {}, {"a": 1}, "0x10", "nan", "inf", "", "\x00", "abc", "1e999", "20", b"20",
           np.array([1.0, 2.0]), np.float64("nan"), np.array(np.inf), Opaque()]


def hostile():
    return st.sampled_from(HOSTILE)


def real(v) -> float | None:
    """The float of a value the oracle knows to be a real number, else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, float, np.integer, np.floating)):
        try:
            return float(v)
        except OverflowError:
            return None
    return None


def invalid(v, lo=None, hi=None, *, lo_open=False, hi_open=False, optional=False) -> bool | None:
    """True when ``v`` is certainly not a number in the range, False when it certainly is,
    None when the oracle cannot tell (strings of numbers, numpy 0-d arrays)."""
    if v is None:
        return not optional
    if isinstance(v, str) or (isinstance(v, np.ndarray) and v.ndim == 0):
        return None
    x = real(v)
    if x is None or not math.isfinite(x):
        return True
    if lo is not None and (x <= lo if lo_open else x < lo):
        return True
    if hi is not None and (x >= hi if hi_open else x > hi):
        return True
    return False


def isin(v, options) -> bool:
    return isinstance(v, str) and v in options


def any_true(*flags) -> bool | None:
    if any(f is True for f in flags):
        return True
    return None if any(f is None for f in flags) else False


def num(lo, hi, *, boundary=()):
    """Valid numbers in [lo, hi], their boundaries, and hostile values."""
    return st.one_of(st.floats(lo, hi), st.sampled_from([lo, hi, *boundary]), hostile(),
                     st.floats(allow_nan=True, allow_infinity=True),
                     st.integers(-10 ** 30, 10 ** 30))


def maybe(strategy):
    return st.one_of(st.none(), strategy)


def choices(*valid):
    return st.one_of(st.sampled_from(valid), hostile(), st.text(max_size=8))


# ----------------------------------------------------------------------------- the API

PLAN_WORDS = ("deviation", "kind", "muscle", "patient", "cap", "pulleys", "alpha", "tone",
              "recession", "PD", "mm")


@fuzz("plan")
@given(fn=st.sampled_from(["plan", "simulate"]), deviation=num(0.0, 100.0, boundary=(1e-9, 100.0001)),
       kind=choices("exo", "eso"), muscle=maybe(choices("LR", "MR", "lr", "SR")),
       cap=maybe(num(0.5, 15.0)), pulleys=choices("active", "fixed"),
       alpha=st.one_of(st.just(1e-3), num(0.0, 1.0), st.floats(1.0, 1e6)),
       tone=maybe(num(0.0, 1.0)), recession=num(0.0, 10.0),
       patient=st.one_of(st.none(), st.just(str(DEFAULT_PATIENT_FILE)), hostile(),
                         st.sampled_from(["/dev/zero", "/", "/nonexistent.urdf", "a\x00b"])))
def test_plan_and_simulate(fn, deviation, kind, muscle, cap, pulleys, alpha, tone, recession,
                           patient):
    from pineye.surgery.planning import plan, simulate

    kw = dict(muscle=muscle, patient=patient, cap_mm=cap, pulleys=pulleys, alpha=alpha,
              tone=tone)
    refuse = any_true(invalid(deviation, 0, 100, lo_open=True),
                      invalid(cap, 0.5, 15, optional=True), invalid(alpha, 0, 1e6),
                      invalid(tone, 0, 1, optional=True),
                      None if isin(kind, ("exo", "eso")) else True,
                      None if isin(pulleys, ("active", "fixed")) else True,
                      None if muscle is None else None,
                      None if patient is None or isinstance(patient, str) else True)
    valid = (refuse is False and muscle is None
             and (patient is None or patient == str(DEFAULT_PATIENT_FILE)))
    if fn == "plan":
        outcome(call_repr(plan, (deviation, kind), kw), plan, deviation, kind,
                must_refuse=False if valid else refuse, _given=PLAN_WORDS, **kw)
    else:
        refuse = any_true(refuse, invalid(recession, 0, None))
        outcome(call_repr(simulate, (recession, deviation, kind), kw), simulate, recession,
                deviation, kind, must_refuse=False if valid and refuse is False else refuse,
                _given=PLAN_WORDS, **kw)


@fuzz("clinical")
@given(fn=st.sampled_from(["nine_gaze", "hess_chart", "plan_procedure", "incomitance_report"]),
       deviation=st.one_of(st.floats(5.0, 60.0), hostile()), kind=choices("exo", "eso"),
       procedure=choices("unilateral", "bilateral", "recess-resect", "none"),
       lateral=num(1.0, 45.0, boundary=(0.0, 45.0001)), vertical=maybe(num(1.0, 45.0)),
       inner=num(1.0, 20.0), outer=num(21.0, 45.0), grid=num(1.0, 15.0, boundary=(1e-6, 0.999)),
       share=maybe(num(0.05, 0.95, boundary=(0.0, 1.0))), resect_cap=maybe(num(0.5, 12.0)),
       criterion=maybe(choices("incomitance", "equal-dose")),
       fellow=st.one_of(st.none(), hostile(), st.just("/dev/zero")),
       params=st.one_of(st.just("plan"), hostile(), st.sampled_from([
           {"deviation_pd": 20, "kind": "exo"}, {"kind": "exo"}, {"deviation_pd": 20, "bogus": 1},
           {1: 2}, {"deviation_pd": 20, "kind": "exo", "patient": None}])))
def test_clinical_api(fn, deviation, kind, procedure, lateral, vertical, inner, outer, grid,
                      share, resect_cap, criterion, fellow, params):
    from pineye.clinical.hess import hess_chart
    from pineye.clinical.ninegaze import incomitance_report, nine_gaze
    from pineye.surgery.procedures import plan_procedure

    extra = {}
    if isin(procedure, ("bilateral",)):
        extra = dict(share=share, fellow_patient=fellow)
    elif isin(procedure, ("recess-resect",)):
        extra = dict(resect_cap_mm=resect_cap, criterion=criterion)
    base = any_true(invalid(deviation, 0, 100, lo_open=True),
                    None if isin(kind, ("exo", "eso")) else True)
    if fn == "incomitance_report":
        if isinstance(params, dict) and params.get("kind") == "exo" and "deviation_pd" in params \
                and len(params) == 2:
            params = dict(params, deviation_pd=deviation) if real(deviation) else params
        refuse = (None if isinstance(params, dict) and set(params) <= {"deviation_pd", "kind",
                                                                        "patient"}
                  else True)
        if isinstance(params, str) and params == "plan":
            refuse = None
        outcome(call_repr(incomitance_report, (params,), dict(lateral_deg=lateral)),
                incomitance_report, params, lateral_deg=lateral,
                must_refuse=any_true(refuse, invalid(lateral, 0, 45, lo_open=True)))
        return
    if fn == "nine_gaze":
        f, args = nine_gaze, (deviation, kind)
        kw = dict(procedure=procedure, lateral_deg=lateral, vertical_deg=vertical, **extra)
        refuse = any_true(base, invalid(lateral, 0, 45, lo_open=True),
                          invalid(vertical, 0, 45, lo_open=True, optional=True))
    elif fn == "hess_chart":
        f, args = hess_chart, (deviation, kind)
        kw = dict(procedure=procedure, inner_deg=inner, outer_deg=outer, grid_deg=grid, **extra)
        refuse = any_true(base, invalid(inner, 0, 45, lo_open=True),
                          invalid(outer, 0, 45, lo_open=True), invalid(grid, 1, 15))
    else:
        f, args = plan_procedure, (deviation, kind, procedure)
        kw = dict(lateral_deg=lateral, **extra)
        # plan_procedure ignores keywords given as None (its documented default)
        refuse = any_true(base, invalid(lateral, 0, 45, lo_open=True, optional=True),
                          True if isin(procedure, ("none",)) else None)
    if isin(procedure, ("bilateral",)):
        refuse = any_true(refuse, invalid(share, 0, 1, lo_open=True, hi_open=True,
                                          optional=True))
    outcome(call_repr(f, args, kw), f, *args, must_refuse=refuse, **kw)


def _axes():
    ok = st.tuples(*[st.floats(8e-3, 16e-3)] * 3)
    return st.one_of(ok, hostile(), st.just({"a": 0.012, "b": 0.012, "c": 0.012}),
                     st.just((0.012, 0.012)), st.just((0.012, float("nan"), 0.012)),
                     st.just(np.zeros((0, 3))), st.just([[0.012] * 3]),
                     st.just((12.0, 12.0, 12.0)))


def _insertions():
    from pineye.model.variants import reference_muscles

    ref = np.array([m.insertion for m in reference_muscles()])
    return st.one_of(st.just(ref), st.just(ref[:1]), st.just(np.zeros((0, 3))),
                     st.just(ref[:, :2]), st.just(ref.tolist() + [[1.0]]),
                     st.just(np.full((6, 3), np.nan)), st.just([[0.0, 0.0, 0.0]]), hostile(),
                     st.just([["a", "b", "c"]]), st.just(ref * 1e6))


def _insertion_arcs(spec):
    """Each rectus's limbus arc (m) of a generated spec (mirrored back for a left eye)."""
    from pineye.model.variants import limbus_arc_distance

    ins = np.array([m.insertion for m in spec.muscles[:4]])
    centre = np.array(spec.globe_centre_m)
    if spec.side == "left":
        ins, centre = ins * [1, 1, -1], centre * [1, 1, -1]
    return np.asarray(limbus_arc_distance(spec.semi_axes_m, ins - centre))


def _generated_with_arcs(kw):
    """generate_patient(**kw); with the arc rule every rectus keeps its reference limbus arc
    (or the measured one): a Fault ("silent wrong") otherwise."""
    from pineye.model import variants

    spec = variants.generate_patient(**kw)
    if kw.get("insertions", "arc") == "arc":
        ref = _insertion_arcs(variants.reference_spec("right"))
        want = ref.copy()
        for k, v in (kw.get("insertion_mm") or {}).items():
            want[["LR", "MR", "SR", "IR"].index(k.strip().upper())] = float(v) * 1e-3
        got = _insertion_arcs(spec)
        if not np.allclose(got, want, atol=1e-9):
            raise Fault("silent wrong", f"limbus arcs {got * 1e3} mm, expected {want * 1e3} mm")
    return spec


@fuzz("model")
@given(fn=st.sampled_from(["generate_patient", "generate_patient", "write_patient_file",
                           "myopic_semi_axes", "semi_axes_from_axial_length",
                           "carry_insertions", "listing_rotation", "load_patient", "pd_grid",
                           "limbus_arc_distance"]),
       refraction=num(-15.0, 6.0, boundary=(-15.0001, 6.0001, -14.6)),
       base=num(7e-3, 20e-3, boundary=(6.9e-3, 19.9e-3, 0.012)),
       axial=num(21.9, 29.25), axes=_axes(), axes_mm=maybe(st.one_of(
           st.tuples(*[st.floats(8.0, 16.0)] * 3), hostile())),
       insertions=_insertions(), rule=choices("arc", "scaled"), side=choices("right", "left"),
       name=maybe(st.one_of(st.text(max_size=12), hostile(), st.just("eye\n"))),
       option=st.sampled_from([{}, {"growth": "posterior"}, {"rotation_centre": "measured"},
                               {"pulley_position": "myopic"}, {"muscles": "reference"},
                               {"growth": np.array(["centre"])}, {"muscles": ["adapted"]},
                               {"insertion_mm": {"LR": 7.0}}, {"insertion_mm": {"lr": "6.5"}},
                               {"insertion_mm": {1: 7.0}}, {"insertion_mm": {"SO": 7.0}},
                               {"pulley_offsets_mm": {"LR": (0, -1, 1)}},
                               {"pulley_offsets_mm": {"LR": "123"}},
                               {"pulley_offsets_mm": {"LR": {"a": 1, "b": 2, "c": 3}}},
                               {"pulley_offsets_mm": {"LR": (0, float("nan"), 0)}}]),
       angles=st.tuples(num(-1.5, 1.5), num(-1.5, 1.5)),
       side_sign=st.one_of(st.sampled_from([1.0, -1.0]), hostile()),
       grid=st.tuples(num(1.0, 100.0), num(1.0, 100.0), num(0.5, 50.0, boundary=(1e-7,))),
       path=st.one_of(st.none(), st.just(str(DEFAULT_PATIENT_FILE)), hostile(),
                      st.sampled_from(["/dev/zero", "/dev/null", "/", "/nonexistent", "x\x00"])))
def test_model_api(fn, refraction, base, axial, axes, axes_mm, insertions, rule, side, name,
                   option, angles, side_sign, grid, path):
    from pineye.model import variants
    from pineye.model.patient import load_patient
    from pineye.solvers.versions import listing_rotation
    from pineye.studies.myopia import pd_grid

    if fn == "generate_patient":
        kw = dict(refraction_d=refraction, semi_axes_mm=axes_mm, insertions=rule, side=side,
                  name=name, **option)
        bad_option = any(isinstance(v, (list, np.ndarray)) for v in option.values()) or (
            option in ({"insertion_mm": {1: 7.0}}, {"insertion_mm": {"SO": 7.0}},
                       {"pulley_offsets_mm": {"LR": "123"}},
                       {"pulley_offsets_mm": {"LR": {"a": 1, "b": 2, "c": 3}}},
                       {"pulley_offsets_mm": {"LR": (0, float("nan"), 0)}}))
        refuse = any_true(invalid(refraction, -15, 6),
                          None if isin(rule, ("arc", "scaled")) else True,
                          None if isin(side, ("right", "left")) else True,
                          True if bad_option or name == "eye\n" else None,
                          True if axes_mm is not None and isinstance(axes_mm, (dict, str))
                          else None)
        outcome(call_repr(variants.generate_patient, (), kw), _generated_with_arcs, kw,
                must_refuse=refuse, _surface="generate_patient")
    elif fn == "write_patient_file":
        spec = variants.reference_spec("right") if name is None else name
        with tempfile.TemporaryDirectory() as d:
            x = real(refraction)  # the draw picks the target (NaN and infinity: the file)
            pick = int(abs(x)) % 3 if x is not None and math.isfinite(x) else 0
            target = {0: Path(d) / "p.urdf", 1: Path(d) / "sub/", 2: Path(d)}[pick]
            target = str(target) + ("/" if str(target).endswith("sub") else "")
            outcome(call_repr(variants.write_patient_file, (spec, target), {}),
                    variants.write_patient_file, spec, target,
                    must_refuse=True if name is not None or not target.endswith(".urdf")
                    else None)
    elif fn == "myopic_semi_axes":
        outcome(call_repr(variants.myopic_semi_axes, (refraction, base), {}),
                _checked_axes, variants.myopic_semi_axes, refraction, base,
                must_refuse=any_true(invalid(refraction, -15, 6), invalid(base, 7e-3, 20e-3)),
                _surface="myopic_semi_axes")
    elif fn == "semi_axes_from_axial_length":
        outcome(call_repr(variants.semi_axes_from_axial_length, (axial, base), {}),
                _checked_axes, variants.semi_axes_from_axial_length, axial, base,
                must_refuse=any_true(invalid(axial, 0, None, lo_open=True),
                                     invalid(base, 7e-3, 20e-3)),
                _surface="semi_axes_from_axial_length")
    elif fn == "carry_insertions":
        new = axes
        outcome(call_repr(variants.carry_insertions, (insertions, (0.012,) * 3, new, rule), {}),
                variants.carry_insertions, insertions, (0.012,) * 3, new, rule,
                must_refuse=True if isinstance(new, dict) or _empty(insertions) else None)
    elif fn == "limbus_arc_distance":
        outcome(call_repr(variants.limbus_arc_distance, (axes, insertions), {}),
                variants.limbus_arc_distance, axes, insertions,
                must_refuse=True if isinstance(axes, dict) or _empty(insertions) else None)
    elif fn == "listing_rotation":
        a, e = angles
        refuse = any_true(invalid(a, -math.pi / 2, math.pi / 2),
                          invalid(e, -math.pi / 2, math.pi / 2),
                          None if real(side_sign) in (1.0, -1.0) else True)
        outcome(call_repr(listing_rotation, (a, e, side_sign), {}), listing_rotation, a, e,
                side_sign, must_refuse=refuse)
    elif fn == "load_patient":
        refuse = None if path is None or isin(path, (str(DEFAULT_PATIENT_FILE),)) else True
        kw = {} if not isinstance(option.get("growth"), np.ndarray) else {"pulleys": "active",
                                                                          "curves": "abc"}
        outcome(call_repr(load_patient, (path,), kw), load_patient, path,
                must_refuse=True if kw else refuse, **kw)
    else:
        outcome(call_repr(pd_grid, grid, {}), pd_grid, *grid,
                must_refuse=any_true(*(invalid(g, 0, 100, lo_open=True) for g in grid)))


def _empty(x) -> bool:
    try:
        return np.size(np.asarray(x, dtype=object)) == 0
    except Exception:  # ragged
        return False


def _checked_axes(fn, *args):
    """The semi-axes, which must lie in the human range (else they are silently wrong)."""
    from pineye.model.patient import SEMI_AXIS_RANGE_M

    out = fn(*args)
    lo, hi = SEMI_AXIS_RANGE_M
    if not all(lo <= a <= hi for a in out):
        raise Fault("silent wrong", f"semi-axes {out} outside the human range")
    return out


@fuzz("activation")
@given(R=st.one_of(st.just("eye"), st.just("gaze"), hostile(), st.just(np.full((3, 3), np.nan)),
                   st.just(np.ones((3, 3))), st.just(np.eye(4)), st.just(2 * np.eye(3))),
       alpha=num(0.0, 1.0), tone=num(0.0, 1.0), solver=choices("proxsuite"))
def test_activations_holding_gaze(R, alpha, tone, solver, patient_model):
    from pineye.solvers.activation import activations_holding_gaze
    from pineye.solvers.versions import listing_rotation

    rotation = ({"eye": np.eye(3), "gaze": listing_rotation(0.3, -0.2)}[R]
                if isin(R, ("eye", "gaze")) else R)
    refuse = any_true(invalid(alpha, 0, 1e6), invalid(tone, 0, 1),
                      None if isin(R, ("eye", "gaze")) else True)
    outcome(call_repr(activations_holding_gaze, (R,), dict(alpha=alpha, tone=tone)),
            activations_holding_gaze, rotation, patient_model.patient, alpha=alpha, tone=tone,
            solver=solver, must_refuse=refuse)


# ----------------------------------------------------------------------------- patient files

REFERENCE_XML = DEFAULT_PATIENT_FILE.read_text()


def _numeric_sites(root):
    """(element, attribute) pairs whose value is a number or a list of numbers."""
    out = []
    for el in root.iter():
        for k, v in el.attrib.items():
            try:
                [float(t) for t in v.split()]
            except ValueError:
                continue
            if v.split():
                out.append((el, k))
    return out


MUTATIONS = ("nan", "inf", "-inf", "negative", "huge", "zero", "tiny", "text")
REFUSED_MUTATIONS = ("nan", "inf", "-inf", "text")
ENTITY_FILES = {
    "external": ('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY x SYSTEM '
                 '"file:///etc/passwd">]>\n<robot name="&x;"><link name="globe"/></robot>'),
    "laughs": ('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY a "aaaaaaaaaa">'
               + "".join(f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">'
                         for i in range(8))
               + ']>\n<robot name="&i;"><link name="globe"/></robot>'),
}


def _mutated(site_index: int, mutation: str, structural: str | None, element_index: int,
             big: str = ""):
    """The reference file with every number of one numeric attribute (the site) replaced by
    the mutation's value (``big`` for "big": the value lands on the site it names)."""
    root = ET.fromstring(REFERENCE_XML)
    ET.register_namespace("pineye", NS)
    sites = _numeric_sites(root)
    el, attr = sites[site_index % len(sites)]
    n = len(el.get(attr).split())
    value = {"nan": "nan", "inf": "inf", "-inf": "-inf", "negative": "-0.012",
             "huge": "1e300", "zero": "0", "tiny": "1e-300", "text": "abc", "big": big}[mutation]
    el.set(attr, " ".join([value] * n))
    present = True
    if structural is not None:
        children = list(root)
        child = children[element_index % len(children)]
        if structural == "remove":
            root.remove(child)
            present = any(e is el for e in root.iter())  # the site may have gone with it
        elif structural == "duplicate":
            root.append(child)
        elif structural == "pulley_at_centre":
            for p in root.iter(f"{{{NS}}}pulley"):
                p.set("xyz", "0 0 0")
                break
        elif structural == "origin_at_centre":
            for p in root.iter(f"{{{NS}}}origin"):
                p.set("xyz", "0 0 0")
                break
    return ET.tostring(root, encoding="unicode"), f"{el.tag}@{attr}={value[:12]}", present


ENTITY_FILES.update({
    "xinclude": ('<?xml version="1.0"?>\n<robot name="x" '
                 'xmlns:xi="http://www.w3.org/2001/XInclude"><xi:include href="/etc/passwd" '
                 'parse="text"/><link name="globe"/></robot>'),
    "parameter_entity": ('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY % p SYSTEM '
                         '"http://127.0.0.1:9/x.dtd"> %p;]>\n<robot name="x"/>'),
})
HUGE_NUMBERS = ("1" + "0" * 400, "1e999", "-1e999", "9" * 5000, "1e-400", "0x1p3", "1_000")


@fuzz("patient_file")
@given(site=st.integers(0, 10 ** 6), mutation=st.sampled_from(MUTATIONS + ("big",)),
       structural=st.sampled_from([None, None, "remove", "duplicate", "pulley_at_centre",
                                   "origin_at_centre", "pulley_at_origin", "external",
                                   "laughs", "xinclude", "parameter_entity"]),
       element=st.integers(0, 10 ** 6),
       then=st.sampled_from(["none"] * 18 + ["plan", "describe"]),
       big=st.sampled_from(HUGE_NUMBERS))
def test_mutated_patient_files(site, mutation, structural, element, then, big):
    from pineye.clinical.describe import describe_patient
    from pineye.model.patient import load_patient
    from pineye.surgery.planning import plan

    if structural in ENTITY_FILES:
        text, what = ENTITY_FILES[structural], f"entities: {structural}"
        refuse = True if structural != "xinclude" else None
    else:
        text, what, present = _mutated(site, mutation,
                                       None if structural == "pulley_at_origin" else structural,
                                       element, big)
        if structural == "pulley_at_origin":  # the LR pulley at its origin
            root = ET.fromstring(text)
            lr = next(m for m in root.iter(f"{{{NS}}}muscle") if m.get("name") == "LR")
            lr.find(f"{{{NS}}}pulley").set("xyz", lr.find(f"{{{NS}}}origin").get("xyz"))
            text = ET.tostring(root, encoding="unicode")
        what += f" {structural or ''}"
        # Not a finite number in the syntax of XML Schema (1e-400 is one: it reads as 0):
        # refused wherever it stands. A finite value may be harmless where the static model
        # does not look (inertia, the orientation of a fixed link, the globe's mass).
        not_a_number = mutation in REFUSED_MUTATIONS or (mutation == "big" and big != "1e-400")
        harmless_site = "inertia" in what or "rpy" in what or "mass" in what
        refuse = True if ((present and not_a_number)
                          or structural in ("pulley_at_centre", "origin_at_centre",
                                            "pulley_at_origin")
                          or (present and mutation in ("huge", "tiny") and not harmless_site
                              and ("f_max" in what or "slack" in what or "fibre" in what))
                          ) else None
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "mutated.urdf"
        f.write_text(text)
        kind = outcome(f"load_patient({what})", load_patient, f, must_refuse=refuse)
        if kind == "ok" and then == "plan":
            outcome(f"plan(20, 'exo', patient={what})", plan, 20.0, "exo", patient=f)
        elif kind == "ok" and then == "describe":
            outcome(f"describe_patient({what})", describe_patient, f)


# ----------------------------------------------------------------------------- OpenSim files


def _osim_reference() -> str:
    from pineye.interop.opensim import upat_v4_text

    return upat_v4_text()


OSIM_TEXT = None
OSIM_MUTATIONS = ("nan", "inf", "-1e999", "1" + "0" * 400, "abc", "", "1j", "\x01", "-0.05",
                  "0", "1e300", "1e-300")


def _osim_mutant(index: int, value: str, remove: bool) -> tuple[str, str]:
    global OSIM_TEXT
    if OSIM_TEXT is None:
        OSIM_TEXT = _osim_reference()
    root = ET.fromstring(OSIM_TEXT)
    leaves = [el for el in root.iter() if el.text and el.text.strip() and len(el) == 0]
    el = leaves[index % len(leaves)]
    what = f"<{el.tag}>"
    if remove:
        parent = next(p for p in root.iter() if el in list(p))
        parent.remove(el)
        what += " removed"
    else:
        el.text = value
        what += f"={value[:12]!r}"
    return ET.tostring(root, encoding="unicode"), what


@fuzz("osim")
@given(fn=st.sampled_from(["import", "import", "import", "export"]), index=st.integers(0, 10 ** 6),
       value=st.sampled_from(OSIM_MUTATIONS), remove=st.booleans(),
       entity=st.sampled_from([None, None, None, "external", "laughs", "xinclude"]),
       via=st.sampled_from(["text", "file"]), side=choices("right", "left"),
       source=st.one_of(st.sampled_from(["model", "file", "patient"]), hostile()),
       activations=st.one_of(st.none(), st.just([0.1] * 6), hostile(), st.just([0.1] * 5),
                             st.just([1j] * 6), st.just(["abc"] * 6), st.just([2.0] * 6)),
       damping=st.one_of(st.just(0.0), hostile(), st.floats(0, 1.0)),
       name=st.one_of(st.none(), st.just("eye"), hostile(), st.just("x" * 300)))
def test_opensim_files(fn, index, value, remove, entity, via, side, source, activations,
                       damping, name, patient_model):
    from pineye.interop.opensim import export_osim, import_osim

    if fn == "import":
        if entity is not None:
            text, what = ENTITY_FILES[entity], f"entities: {entity}"
        else:
            text, what = _osim_mutant(index, value, remove)
        with tempfile.TemporaryDirectory() as d:
            src = text
            if via == "file":
                src = Path(d) / "m.osim"
                src.write_text(text)
            outcome(f"import_osim({what}, side={side!r})", import_osim, src, side=side,
                    must_refuse=any_true(None if isin(side, ("right", "left")) else True,
                                         True if entity in ("external", "laughs") else None))
        return
    with tempfile.TemporaryDirectory() as d:
        src = {"model": patient_model, "file": str(DEFAULT_PATIENT_FILE),
               "patient": patient_model.patient}.get(source, source) if isinstance(
            source, str) else source
        kw = dict(activations=activations, tissue_damping_nms_per_rad=damping, name=name)
        refuse = any_true(None if isinstance(source, str) and source in ("model", "file",
                                                                          "patient") else True,
                          None if activations is None or (isinstance(activations, list)
                                                          and activations == [0.1] * 6)
                          else True,  # (no `in`: an array's == is elementwise)
                          invalid(damping, 0, 1e3, optional=True),  # None: the default
                          # a name is any text of at most 200 characters without NUL ("20",
                          # "nan" and "0x10" are names; "" and None leave the eye's own)
                          None if name is None or (isinstance(name, str) and len(name) <= 200
                                                   and "\x00" not in name) else True)
        outcome(call_repr(export_osim, (source, "out.osim"), kw), export_osim, src,
                Path(d) / "out.osim", must_refuse=refuse, **kw)


# ----------------------------------------------------------------------------- describe


@fuzz("describe")
@given(patient=st.one_of(st.sampled_from(["model", "spec", "path", "pathobj", "none",
                                          "patient", "fixed"]), hostile()),
       pulleys=choices("active", "fixed"))
def test_describe_patient(patient, pulleys, patient_model):
    from pineye.clinical.describe import describe_patient
    from pineye.model.patient import load_patient
    from pineye.model.variants import reference_spec

    value = {"model": patient_model, "spec": reference_spec("right"),
             "path": str(DEFAULT_PATIENT_FILE), "pathobj": DEFAULT_PATIENT_FILE, "none": None,
             "patient": patient_model.patient,
             "fixed": None}.get(patient, patient) if isinstance(patient, str) else patient
    if isinstance(patient, str) and patient == "fixed":
        value = load_patient(pulleys="fixed")
    # None (drawn as itself or as "none") is the bundled eye, as documented
    known = patient is None or (isinstance(patient, str)
                                and patient in ("model", "spec", "path", "pathobj", "none"))
    refuse = any_true(None if isin(pulleys, ("active", "fixed")) else True,
                      None if known else (True if not isinstance(patient, str) or patient in (
                          "patient", "fixed") else None))
    outcome(f"describe_patient({patient!r}, pulleys={pulleys!r})", describe_patient, value,
            pulleys=pulleys, must_refuse=refuse)


# ----------------------------------------------------------------------------- measurements

MEASUREMENT_FILES = {
    "csv": "position,horizontal_pd,vertical_pd\nprimary,20,0\n",
    "csv9": ("position,horizontal_pd,vertical_pd\nprimary,20,0\nright,22,0\nleft,18,0\n"),
    "json": json.dumps({"measurements": [{"position": "primary", "horizontal_pd": 20}]}),
    "bad_json": "{", "nan": "position,horizontal_pd,vertical_pd\nprimary,nan,0\n",
    "huge": "position,horizontal_pd,vertical_pd\nprimary," + "9" * 400 + ",0\n",
    "zero": "position,horizontal_pd,vertical_pd\nprimary,0,0\n",
    "unknown": "position,horizontal_pd,vertical_pd\nsideways,20,0\n",
    "binary": "\udcff\udcfe", "empty": "",
}


@fuzz("measurements")
@given(fn=st.sampled_from(["read_measurements"] * 6 + ["fit_measurements", "plan_measured"]),
       content=st.sampled_from(list(MEASUREMENT_FILES)),
       given_as=st.sampled_from(["path", "str", "bytes", "none", "int", "records", "fifo",
                                 "dir"]),
       kind=choices("exo", "eso"), pathology=choices("comitant", "overacting", "paretic"))
def test_measurements(fn, content, given_as, kind, pathology):
    from pineye.surgery.fit import fit_measurements, plan_measured
    from pineye.surgery.measurements import read_measurements

    with tempfile.TemporaryDirectory() as d:
        suffix = ".json" if content in ("json", "bad_json") else ".csv"
        p = Path(d) / f"m{suffix}"
        body = MEASUREMENT_FILES[content]
        p.write_bytes(body.encode("utf-8", "surrogateescape"))
        arg = {"path": p, "str": str(p), "bytes": str(p).encode(), "none": None, "int": 3,
               "records": [{"position": "primary", "horizontal_pd": 20}],
               "fifo": Path(d) / "fifo", "dir": Path(d)}[given_as]
        if given_as == "fifo":
            os.mkfifo(arg)
        bad_file = content in ("bad_json", "nan", "huge", "zero", "unknown", "binary", "empty")
        refuse = any_true(True if given_as in ("bytes", "none", "int", "fifo", "dir") else None,
                          True if bad_file and given_as in ("path", "str") else None)
        if fn == "read_measurements":
            if given_as == "records":
                refuse = True
            outcome(f"read_measurements({given_as}: {content})", read_measurements, arg,
                    must_refuse=refuse, _timeout=180)
        elif given_as in ("path", "bytes", "none", "int", "fifo", "dir") or content == "csv":
            f = fit_measurements if fn == "fit_measurements" else plan_measured
            refuse = any_true(refuse if given_as != "records" else None,
                              None if isin(kind, ("exo", "eso")) else True,
                              None if isin(pathology, ("comitant", "overacting", "paretic"))
                              else True)
            outcome(f"{fn}({given_as}: {content}, {kind!r}, pathology={pathology!r})", f, arg,
                    kind, pathology=pathology, must_refuse=refuse)


# ----------------------------------------------------------------------------- the output rule

TARGETS = ("fresh", "existing", "symlink_outside", "dangling_outside", "symlink_inside",
           "directory", "device", "fifo", "trailing_slash", "missing_parent")


def _lstat(p: Path):
    try:
        s = os.lstat(p)
    except FileNotFoundError:
        return None
    content = p.read_bytes() if stat.S_ISREG(s.st_mode) else None
    return (s.st_mode, s.st_rdev, content, os.readlink(p) if stat.S_ISLNK(s.st_mode) else None)


def _tree(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            out[str(p.relative_to(root))] = _lstat(p)
    return out


def _target(kind: str, d: Path, name: str) -> tuple[Path | str, Path]:
    """An output path of the given kind (inside d/out) and the file outside it a write must
    never reach."""
    out, outside = d / "out", d / "outside"
    out.mkdir()
    outside.write_bytes(b"outside: must not change\n")
    p = out / name
    if kind == "existing":
        p.write_bytes(b"old contents\n")
    elif kind == "symlink_outside":
        p.symlink_to(outside)
    elif kind == "dangling_outside":
        p.symlink_to(d / "victim")
    elif kind == "symlink_inside":
        (out / "real").write_bytes(b"inside\n")
        p.symlink_to(out / "real")
    elif kind == "directory":
        p.mkdir()
    elif kind == "device":
        os.mknod(p, stat.S_IFCHR | 0o600, os.makedev(1, 3))  # a /dev/null
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "trailing_slash":
        return str(out / "sub") + os.sep, outside
    elif kind == "missing_parent":
        return out / "a" / "b" / name, outside
    return p, outside


def _writer(name: str, patient_model):
    """(file name, write(path, force)) of a writer of the API or the command line."""
    from pineye.interop.opensim import export_osim, import_osim, upat_v4_text
    from pineye.model import variants

    def cli(*argv):
        def run(path, force):
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main([str(a) for a in argv] + [str(path)] + (["--force"] if force else []))
            if code == 2:
                raise InputError(err.getvalue())  # the command refused: a clear error
            if code != 0 or "Traceback" in err.getvalue():
                raise Fault("foreign exception", f"exit {code}: {err.getvalue()}")
        return run

    upat = upat_v4_text()
    return {
        "write_patient_file": ("p.urdf", lambda p, f: variants.write_patient_file(
            variants.reference_spec("right"), p, force=f)),
        "export_osim": ("m.osim", lambda p, f: export_osim(patient_model, p, force=f)),
        "import_osim": ("i.urdf", lambda p, f: import_osim(upat, p, force=f)),
        "write_text": ("t.txt", lambda p, f: __import__("pineye.outputs").outputs.write_text(
            p, "x\n", f)),
        "cli patient --out": ("c.urdf", cli("patient", "--out")),
        "cli export --osim": ("c.osim", cli("export", "--osim")),
    }[name]


@fuzz("outputs", minimum=12)
@given(writer=st.sampled_from(["write_patient_file", "export_osim", "import_osim", "write_text",
                               "cli patient --out", "cli export --osim"]),
       target=st.sampled_from(TARGETS), force=st.booleans())
def test_output_rule(writer, target, force, patient_model):
    name, write = _writer(writer, patient_model)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        path, outside = _target(target, d, name)
        before = _tree(d)
        kind = outcome(f"{writer} -> {target} (force={force})", write, path, force,
                       _surface=f"output rule: {writer}", _timeout=300,
                       must_refuse=target not in ("fresh", "missing_parent")
                       and not (target == "existing" and force))
        after = _tree(d)
        changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
        allowed = set()
        if kind == "ok":
            rel = Path(path).relative_to(d)
            allowed = {str(rel)} | {str(q) for q in rel.parents if str(q) != "."}
        leftovers = [k for k in after if Path(k).name.startswith(".")]
        if changed - allowed or leftovers:
            record(f"output rule: {writer}", "file outside/overwritten",
                   f"{writer} -> {target} (force={force})",
                   f"changed {sorted(changed - allowed)}, left {leftovers}")


# ----------------------------------------------------------------------------- the input rule

INPUTS = ("fifo", "dev_zero", "directory", "symlink_loop", "long_name", "long_path", "big",
          "missing", "not_utf8", "empty", "nul", "bytes", "int", "none_or_default", "dangling")


def _input(kind: str, d: Path):
    if kind == "fifo":
        os.mkfifo(d / "fifo")
        return d / "fifo"
    if kind == "symlink_loop":
        (d / "loop").symlink_to(d / "loop")
        return d / "loop"
    if kind == "big":
        (d / "big").write_bytes(b" " * (5 * 1024 * 1024))
        return d / "big"
    if kind == "not_utf8":
        (d / "bin").write_bytes(b"\xff\xfe\x00<robot/>")
        return d / "bin"
    if kind == "empty":
        (d / "empty").write_bytes(b"")
        return d / "empty"
    if kind == "dangling":
        (d / "dangling").symlink_to(d / "nowhere")
        return d / "dangling"
    return {"dev_zero": "/dev/zero", "directory": d, "long_name": str(d / ("x" * 300)),
            "long_path": "/" + "a/" * 3000 + "f", "missing": d / "missing.urdf",
            "nul": "a\x00b", "bytes": str(d).encode(), "int": 7,
            "none_or_default": None}[kind]


def _reader(name: str):
    from pineye.clinical.describe import describe_patient
    from pineye.interop.opensim import import_osim
    from pineye.model.patient import load_patient
    from pineye.studies.clinical import load_clinical_table
    from pineye.surgery.measurements import read_measurements

    def cli(*argv):
        def run(path):
            err = io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                code = main([*argv, str(path)])
            if code == 2 and "Traceback" not in err.getvalue():
                raise InputError(err.getvalue())
            raise Fault("foreign exception" if code not in (0, 2, 3) else "silent wrong",
                        f"exit {code}: {err.getvalue()[-500:]}")
        return run

    return {"load_patient": load_patient, "describe_patient": describe_patient,
            "read_measurements": read_measurements, "import_osim": import_osim,
            "load_clinical_table": load_clinical_table,
            "plan(patient=)": lambda p: pineye.plan(20, "exo", patient=p),
            "cli describe --patient": cli("describe", "--patient"),
            "cli import --osim": cli("import", "--out", "/nonexistent-dir/x.urdf", "--osim"),
            "cli plan --measurements": cli("plan", "--exo", "--measurements")}[name]


@fuzz("inputs", minimum=12)
@given(reader=st.sampled_from(["load_patient", "describe_patient", "read_measurements",
                               "import_osim", "load_clinical_table", "plan(patient=)",
                               "cli describe --patient", "cli import --osim",
                               "cli plan --measurements"]),
       kind=st.sampled_from(INPUTS))
def test_input_rule(reader, kind):
    with tempfile.TemporaryDirectory() as d:
        path = _input(kind, Path(d))
        if kind == "none_or_default" and not reader.startswith("cli"):
            return  # None is the bundled file for these: not a hostile input
        outcome(f"{reader}({kind})", _reader(reader), path, must_refuse=True,
                _surface=f"input rule: {reader}", _timeout=180)


# ----------------------------------------------------------------------------- command line

# Every command of the command line (the study sub-commands by name), and the long-running
# ones driven only with a bad size (which must be refused before any work).
CLI_COMMANDS = ["plan", "simulate", "ninegaze", "procedure", "hess", "describe", "patient",
                "export", "import", "gaze", "validate", "validate-range", "calibrate",
                "myopia", "sensitivity", "sensitivity-tornado", "activations", "assumptions",
                "plantchecks", "comitance", "bench", "serve"]
CLI_NAMES = {"myopia": "study myopia", "sensitivity": "study sensitivity",
             "sensitivity-tornado": "study sensitivity", "activations": "study activations",
             "assumptions": "study assumptions", "plantchecks": "study plantchecks",
             "comitance": "study comitance", "validate-range": "validate"}

NUMBERS = ["20", "25", "5", "0", "-1", "nan", "inf", "-inf", "1e12", "1e-7", "1e400", "0x10",
           "", "abc", "101", "0.5", "3.5", "-14.6", "45", "1e-6"]


def _sandbox(d: Path) -> dict:
    """A tree with the traps a command must not fall into: an --out with a dangling symlink
    and a symlink to a file outside it, a directory where an output goes, a FIFO."""
    out = d / "out"
    out.mkdir()
    outside = d / "outside.txt"
    outside.write_text("outside --out: must not change\n")
    (d / "patient.urdf").write_text(REFERENCE_XML)
    os.mkfifo(d / "fifo")
    (d / "adir").mkdir()
    (out / "hess.json").symlink_to(d / "victim.json")  # dangling, outside --out
    (out / "hess_preop.png").symlink_to(outside)
    (out / "validation.csv").mkdir()
    (out / "myopia.png").symlink_to(d / "victim.png")
    (d / "m.osim").write_text(_osim_reference())
    return {"out": out, "patient": d / "patient.urdf", "fifo": d / "fifo", "dir": d / "adir",
            "osim": d / "m.osim"}


def _snapshot(root: Path, skip: Path) -> dict:
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if here == skip or skip in here.parents:
            dirnames[:] = []
            continue
        for n in dirnames + filenames:
            p = here / n
            if p == skip:  # --out itself changes (its mtime) when a file is written in it
                continue
            st_ = os.lstat(p)
            snap[str(p)] = (st_.st_mode, st_.st_size, st_.st_mtime_ns,
                            os.readlink(p) if p.is_symlink() else None)
    return snap


def _paths(box):
    return st.sampled_from([str(box_key) for box_key in ("patient", "fifo", "dir", "dev_zero",
                                                         "missing", "nul")])


def _argv(draw, box) -> tuple[list[str], bool, str]:
    """A command line and whether it must be refused (exit 2) for sure."""
    path_of = {"patient": str(box["patient"]), "fifo": str(box["fifo"]), "dir": str(box["dir"]),
               "dev_zero": "/dev/zero", "missing": str(box["dir"] / "no.urdf"), "nul": "a\x00b"}
    cmd = draw(st.sampled_from(CLI_COMMANDS))
    n = lambda: draw(st.sampled_from(NUMBERS))  # noqa: E731
    p = lambda: path_of[draw(st.sampled_from(list(path_of)))]  # noqa: E731
    out = str(box["out"])
    argv, must_fail = [], False
    if cmd in ("plan", "simulate", "ninegaze", "procedure", "hess"):
        argv = [cmd, "--deviation", n(), draw(st.sampled_from(["--exo", "--eso"]))]
        if cmd == "simulate":
            argv += ["--recession", n()]
        if draw(st.booleans()):
            argv += ["--patient", p()]
        if draw(st.booleans()):
            argv += ["--cap", n()]
        if cmd in ("plan", "ninegaze", "procedure", "hess"):
            procs = ["unilateral", "bilateral", "recess-resect"] + (
                ["none"] if cmd in ("ninegaze", "hess") else [])
            if cmd == "procedure" or draw(st.booleans()):
                proc = draw(st.sampled_from(procs))
                argv += ["--procedure", proc]
                if proc == "bilateral" and draw(st.booleans()):
                    argv += ["--share", n()]
                if proc == "bilateral" and draw(st.booleans()):
                    argv += ["--fellow-patient", p()]
                if proc == "recess-resect" and draw(st.booleans()):
                    argv += ["--resect-cap", n()]
        if cmd in ("plan", "ninegaze", "procedure") and draw(st.booleans()):
            argv += ["--lateral", n()]
        if cmd == "ninegaze" and draw(st.booleans()):
            argv += ["--vertical", n()]
        if cmd == "hess":
            for flag in ("--inner", "--outer", "--grid"):
                if draw(st.booleans()):
                    argv += [flag, n()]
            argv += ["--out", out] + (["--force"] if draw(st.booleans()) else [])
        if draw(st.booleans()):
            argv.append("--json")
    elif cmd in ("export", "import"):
        flag = "--osim"
        target = draw(st.sampled_from([out + "/new.osim", out + "/hess.json",
                                       out + "/hess_preop.png", str(box["dir"]),
                                       out + "/validation.csv", out + "/"]))
        if cmd == "export":
            argv = ["export", flag, target]
            if draw(st.booleans()):
                argv += ["--patient", p()]
            if draw(st.booleans()):
                argv += ["--activations", draw(st.sampled_from(["healthy", "zero", "bogus"]))]
        else:
            src = draw(st.sampled_from([p(), str(box["osim"])]))
            argv = ["import", flag, src, "--out", target.replace(".osim", ".urdf")]
            if draw(st.booleans()):
                argv += ["--side", draw(st.sampled_from(["right", "left", "up"]))]
            if draw(st.booleans()):
                argv += ["--name", draw(st.sampled_from(["eye", "", "x" * 300, "a\nb"]))]
        argv += ["--force"] if draw(st.booleans()) else []
    elif cmd == "gaze":
        argv = ["gaze", "--deviation", n(), draw(st.sampled_from(["--exo", "--eso"]))]
        if draw(st.booleans()):
            argv += ["--lateral", n()]
        if draw(st.booleans()):
            argv += ["--vertical", n()]
    elif cmd == "plantchecks":
        argv = ["study", "plantchecks", "--tone", n()]
        try:
            must_fail = not 0.0 <= float(argv[-1]) <= 1.0 or "x" in argv[-1]
        except ValueError:
            must_fail = True
    elif cmd == "comitance":
        argv = ["study", "comitance", "--deviation", n(), "--exo", "--lateral", n()]
        must_fail = argv[3] in ("-1", "nan", "inf", "-inf", "1e12", "1e400", "0x10", "",
                                "abc", "101", "0") or argv[-1] in (
            "-1", "nan", "inf", "-inf", "1e12", "1e400", "0x10", "", "abc", "101", "0")
        # 1e-7 PD is in the range (> 0): its plan overcorrects without any recession, a
        # no-solution (exit 3) found before the study's sweep of the field
        if not must_fail and argv[3] != "1e-7":
            argv[3] = "nan"  # a full comitance study is too long for a fuzz input
            must_fail = True
    elif cmd == "describe":
        argv = ["describe", "--patient", p()] + (["--json"] if draw(st.booleans()) else [])
    elif cmd == "patient":
        argv = ["patient", "--out", draw(st.sampled_from(
            [out + "/new.urdf", out + "/hess.json", out + "/hess_preop.png", str(box["dir"]),
             out + "/validation.csv"]))]
        argv += draw(st.sampled_from([["--refraction", n()], ["--axial-length", n()],
                                      ["--semi-axes", n(), n(), n()], []]))
        if draw(st.booleans()):
            argv += ["--name", draw(st.sampled_from(["eye", "", "a b", "x" * 300, "ok-1"]))]
        argv += ["--force"] if draw(st.booleans()) else []
    else:
        # The long-running commands: always with at least one bad size, so that each must be
        # refused before any work (exit 2) - and before anything is written.
        must_fail = True
        bad = draw(st.sampled_from(["nan", "inf", "-1", "0", "1e-7", "1e12", "abc", "1e400"]))
        if cmd == "validate":
            argv = ["validate", "--out", out, "--tone", "2" if bad in ("0", "1e-7") else bad]
        elif cmd == "calibrate":
            argv = ["calibrate", "--out", out, "--calibration-file", out + "/cal.json",
                    "--grid-step", bad]
        elif cmd == "myopia":
            flag = draw(st.sampled_from(["--step", "--pd-max", "--pd-min"]))
            if flag == "--pd-min" and bad in ("1e-7",):
                bad = "-1"
            argv = ["study", "myopia", "--out", out, flag, bad]
            if flag == "--pd-max" and bad == "0":
                pass
        elif cmd == "sensitivity":
            argv = ["study", "sensitivity", "--out", out, "--no-progress", "--pd", bad]
            if bad == "1e-7":
                must_fail = False  # a valid tiny deviation: replaced below
                argv[-1] = "1e12"
                must_fail = True
        elif cmd == "sensitivity-tornado":
            flag = draw(st.sampled_from(["--tornado-pd", "--tornado-eye"]))
            value = bad if flag == "--tornado-pd" else draw(st.sampled_from(["bogus", "", "x"]))
            if flag == "--tornado-pd" and bad == "1e-7":
                value = "1000"
            argv = ["study", "sensitivity", "--out", out, "--no-progress", flag, value]
        elif cmd == "assumptions":
            argv = ["study", "assumptions", "--out", out, "--refractions",
                    draw(st.sampled_from(["-20", "-15.5", "7", "0", "nan", "abc"]))]
        elif cmd == "validate-range":
            argv = ["validate", "--out", out, "--tone", draw(st.sampled_from(
                ["2", "-0.1", "1.5", "nan"]))]
        elif cmd == "serve":
            argv = ["serve", "--port", draw(st.sampled_from(["-1", "70000", "abc", "1e3"]))]
        elif cmd == "activations":
            flag = draw(st.sampled_from(["--step", "--limit"]))
            argv = ["study", "activations", "--out", out, "--no-progress", flag,
                    "0" if bad == "1e-7" and flag == "--limit" else bad]
        else:
            flag = draw(st.sampled_from(["--plans", "--batch", "--baseline", "--cold-repeats"]))
            argv = ["bench", "--skip-cold", flag, draw(st.sampled_from(
                ["-1", "-5", "0", "10000000", "abc", "1.5", "99999999999999999999"]))]
            if draw(st.booleans()):
                argv.append("--quick")
        if draw(st.booleans()):
            argv.append("--force")
    return argv, must_fail, cmd



@fuzz("cli")
@given(data=st.data())
def test_command_line(data):
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        box = _sandbox(root)
        argv, must_fail, cmd = _argv(data.draw, box)
        before = _snapshot(root, box["out"])
        outcome(f"pineye {argv!r}", _run_cli, argv, root, box, before, must_fail,
                _surface=f"pineye {CLI_NAMES.get(cmd, cmd)}")


def _run_cli(argv, root, box, before, must_fail):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:  # --help and friends only
            code = exc.code
    text = err.getvalue()
    if code not in (0, 2, 3) or "Traceback" in text:
        raise Fault("foreign exception", f"exit status {code}\nstderr: {text[-1500:]}")
    if code != 0 and len(text.strip().splitlines()) != 1:
        raise Fault("foreign exception", f"{len(text.strip().splitlines())} lines on stderr: "
                    f"{text[-800:]}")
    after = _snapshot(root, box["out"])
    if after != before:
        changed = sorted(set(after.items()) ^ set(before.items()))
        raise Fault("file outside/overwritten", f"changed outside --out: {changed[:3]}")
    traps = [box["out"] / n for n in ("hess.json", "hess_preop.png", "myopia.png")]
    if not all(t.is_symlink() for t in traps) or not (box["out"] / "validation.csv").is_dir():
        raise Fault("file outside/overwritten", "a symlink or directory in --out was replaced")
    leftovers = [p.name for p in box["out"].iterdir() if p.name.startswith(".")]
    if leftovers:
        raise Fault("file outside/overwritten", f"temporary files left: {leftovers}")
    if must_fail and code != 2:
        raise Fault("silent wrong", f"exit {code}, expected 2 (refused before any work): "
                    f"{text[-300:]}{out.getvalue()[-300:]}")
    if code == 2:
        raise InputError(text)  # refused on one line: a clear error
    if code == 3:
        raise NoSolutionError(text, solver="cli")
    return {"exit": code}


def test_every_command_is_fuzzed():
    """Every command of the command line (and every study) is among the fuzzed ones."""
    from pineye.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a.choices, dict))
    names = set()
    for name, p in sub.choices.items():
        inner = [a for a in p._actions if isinstance(getattr(a, "choices", None), dict)]
        names |= {f"{name} {s}" for s in inner[0].choices} if inner else {name}
    fuzzed = {CLI_NAMES.get(c, c) for c in CLI_COMMANDS}
    assert names <= fuzzed, sorted(names - fuzzed)


# ----------------------------------------------------------------------------- invariants


def _monotone(kind, d1, d2, force_law, pathology):
    """r*(d2) >= r*(d1) for d2 > d1 (or a clear refusal of one of them)."""
    r = []
    for d in (d1, d2):
        try:
            r.append(pineye.plan(d, kind, force_law=force_law, pathology=pathology).recession_mm)
        except NoSolutionError:
            return {"refused": d}
    if r[1] < r[0] - 1e-6:
        raise Fault("silent wrong", f"{d1:g} -> {d2:g} PD needs {r[0]:.4f} -> {r[1]:.4f} mm")
    return {"recessions_mm": r}


def _mirrored(kind, d, left_file):
    """A left eye plans as its mirrored right eye."""
    right = pineye.plan(d, kind)
    left = pineye.plan(d, kind, patient=left_file)
    if left.side != "left" or abs(left.recession_mm - right.recession_mm) > 1e-4:
        raise Fault("silent wrong", f"right {right.recession_mm:.6f} mm, left "
                    f"{left.recession_mm:.6f} mm ({left.side})")
    return {"recession_mm": right.recession_mm}


@pytest.fixture(scope="module")
def left_eye_file(tmp_path_factory):
    from pineye.model import variants

    f = tmp_path_factory.mktemp("left") / "left.urdf"
    variants.write_patient_file(variants.generate_patient(0.0, side="left"), f)
    return f


@fuzz("invariants", minimum=2)
@given(which=st.sampled_from(["monotone", "monotone", "mirror"]), kind=st.sampled_from(["exo", "eso"]),
       d1=st.floats(5.0, 95.0), step=st.floats(0.5, 40.0),
       force_law=st.sampled_from(["lti", "hill"]),
       pathology=st.sampled_from(["comitant", "comitant", "overacting", "paretic"]))
def test_invariants(which, kind, d1, step, force_law, pathology, left_eye_file):
    if which == "mirror":
        outcome(f"mirror({kind!r}, {d1:g})", _mirrored, kind, d1, left_eye_file,
                _surface="invariant: left = mirrored right")
    else:
        d2 = min(100.0, d1 + step)
        outcome(f"monotone({kind!r}, {d1:g} -> {d2:g}, {force_law}, {pathology})", _monotone,
                kind, d1, d2, force_law, pathology,
                _surface="invariant: more deviation, more recession")


def test_hill_plan_beyond_the_models_range_is_refused(monkeypatch):
    """96 PD of exotropia under the Hill law once needed less recession than 65 PD (14.54
    against 14.69 mm, when the comitant command moved the cyclovertical muscles too). With
    the cyclovertical share of the eye's own position the Hill dose grows up to the 100 PD
    limit (96 PD 15.02 mm, 100 PD 15.03 mm); the dose-response check still refuses a plan
    whose recessed eye would keep none of a larger deviation, naming the model's range."""
    from dataclasses import replace

    from pineye.surgery import planning

    r96 = pineye.plan(96.0, "exo", force_law="hill").recession_mm
    assert pineye.plan(100.0, "exo", force_law="hill").recession_mm >= r96 - 1e-6
    real = planning.dose_response_after

    def reversed_response(*args, **kwargs):  # the larger deviation fully corrected, and more
        d = real(*args, **kwargs)
        return replace(d, horizontal_pd=-abs(d.horizontal_pd) - 1.0)

    monkeypatch.setattr(planning, "dose_response_after", reversed_response)
    with pytest.raises(NoSolutionError, match="beyond this model's range") as info:
        pineye.plan(96.0, "exo", force_law="hill")
    assert info.value.solver == "dose_response"


def test_the_dose_response_check_refuses_a_dose_that_needs_no_more(patient_model):
    """check_dose_response on a plan whose recession over-corrects one more PD of deviation
    (the 60 PD plan given 3 mm more: 61 PD then needs less recession) refuses it."""
    import dataclasses

    from pineye.surgery.planning import check_dose_response
    from pineye.surgery.stepwise import healthy_activations

    result = pineye.plan(60.0, "exo", patient=patient_model)
    act = healthy_activations(patient_model, alpha=result.alpha, tone=result.tone)
    check_dose_response(patient_model, act, result, "comitant", alpha=result.alpha,
                        tone=result.tone, solver="proxsuite")  # the plan's own dose: kept
    reversed_ = dataclasses.replace(result, recession_mm=result.recession_mm + 3.0)
    with pytest.raises(NoSolutionError, match="beyond this model's range") as info:
        check_dose_response(patient_model, act, reversed_, "comitant", alpha=result.alpha,
                            tone=result.tone, solver="proxsuite")
    assert info.value.solver == "dose_response"


@pytest.mark.skipif(not FULL, reason="the full run's sweep (PINEYE_FUZZ_FULL=1)")
@pytest.mark.parametrize("kind", ["exo", "eso"])
def test_hill_recession_never_falls_with_deviation(kind):
    """The Hill-law sweep of the issue (65 -> 96 PD needed 14.69 -> 14.54 mm): beyond the
    recession the model can plan, the plan is refused, never smaller."""
    last = 0.0
    for d in (60.0, 65.0, 70.0, 74.0, 75.0, 80.0, 96.0):
        try:
            r = pineye.plan(d, kind, force_law="hill").recession_mm
        except NoSolutionError:
            continue
        assert r >= last - 1e-6, (d, r, last)
        last = r


def test_every_public_function_is_fuzzed():
    """Every function of ``pineye.__all__`` is driven by a surface of this suite."""
    import inspect

    functions = {n for n in pineye.__all__ if inspect.isfunction(getattr(pineye, n))}
    fuzzed = {"plan", "simulate", "nine_gaze", "hess_chart", "plan_procedure",
              "incomitance_report", "generate_patient", "write_patient_file", "load_patient",
              "export_osim", "import_osim", "describe_patient", "read_measurements",
              "fit_measurements", "plan_measured"}
    assert functions <= fuzzed, sorted(functions - fuzzed)


# ----------------------------------------------------------------------------- the issues' cases


def _cli(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    if code:
        assert len(cap.err.strip().splitlines()) == 1, cap.err
    return code, cap.out, cap.err


@pytest.mark.parametrize("what", ["/dev/zero", "fifo", "dir", "big"])
@pytest.mark.parametrize("flag", [("describe", "--patient"),
                                  ("plan", "--deviation", "20", "--exo", "--patient"),
                                  ("plan", "--deviation", "20", "--exo", "--procedure",
                                   "bilateral", "--fellow-patient"),
                                  ("validate", "--out", "OUT", "--table")])
def test_special_files_are_refused_before_reading(capsys, tmp_path, what, flag):
    target = {"/dev/zero": "/dev/zero", "fifo": str(tmp_path / "fifo"), "dir": str(tmp_path),
              "big": str(tmp_path / "big.urdf")}[what]
    if what == "fifo":
        os.mkfifo(target)
    if what == "big":
        Path(target).write_bytes(b" " * (5 * 1024 * 1024))
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in flag] + [target]
    signal.alarm(60)  # a FIFO would block forever, /dev/zero would read until killed
    try:
        code, _, err = _cli(capsys, *argv)
    finally:
        signal.alarm(0)
    assert code == 2
    assert "not a regular file" in err or "bytes" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, needle", [
    (["hess", "--deviation", "20", "--exo", "--grid", "1e-6", "--out", "OUT"], "grid spacing"),
    (["study", "myopia", "--out", "OUT", "--step", "1e-7"], "deviations"),
    (["study", "myopia", "--out", "OUT", "--pd-max", "1e12"], "PD grid's stop"),
    (["study", "myopia", "--out", "OUT", "--pd-max", "inf"], "--pd-max"),
    (["study", "myopia", "--out", "OUT", "--pd-max", "101"], "PD grid's stop"),
    (["calibrate", "--out", "OUT", "--grid-step", "1e-7", "--dry-run"], "grid step"),
    (["bench", "--plans", "-1"], "--plans"),
    (["bench", "--batch", "-5"], "--batch"),
    (["study", "activations", "--limit", "0", "--out", "OUT"], "limit"),
    (["validate", "--tone", "nan", "--out", "OUT"], "--tone"),
    (["patient", "--refraction", "-15.5", "--out", "OUT/p.urdf"], "refraction"),
])
def test_sizes_and_ranges_are_refused_before_any_work(capsys, tmp_path, argv, needle):
    out = tmp_path / "out"
    argv = [a.replace("OUT", str(out)) for a in argv]
    signal.alarm(60)
    try:
        code, _, err = _cli(capsys, *argv)
    finally:
        signal.alarm(0)
    assert code == 2 and needle in err
    assert not out.exists()  # no output directory made for a refused command


def test_patient_that_fails_is_not_written(capsys, tmp_path):
    f = tmp_path / "p.urdf"
    code, _, _ = _cli(capsys, "patient", "--refraction", "-14.6", "--out", str(f))
    assert (code == 0) == f.exists()  # written only when reported as written


def test_symlinks_out_of_out_are_not_written_through(capsys, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.json"
    (out / "hess.json").symlink_to(victim)  # dangling
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"keep")
    for force in ([], ["--force"]):
        code, _, err = _cli(capsys, "hess", "--deviation", "20", "--exo", "--procedure", "none",
                            "--out", str(out), *force)
        assert code == 2 and "symlink" in err
        assert not victim.exists()
    (out / "hess.json").unlink()
    (out / "hess_preop.png").symlink_to(outside)
    code, _, err = _cli(capsys, "hess", "--deviation", "20", "--exo", "--procedure", "none",
                        "--out", str(out), "--force")
    assert code == 2 and outside.read_bytes() == b"keep"
    assert sorted(p.name for p in out.iterdir()) == ["hess_preop.png"]


def test_a_failure_midway_leaves_nothing(capsys, tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "hess_postop.png").mkdir(parents=True)  # a directory where an output goes
    code, _, err = _cli(capsys, "hess", "--deviation", "20", "--exo", "--out", str(out),
                        "--force")
    assert code == 2 and "directory" in err
    assert sorted(p.name for p in out.iterdir()) == ["hess_postop.png"]
    # a writer that fails after the first file: nothing of the command is left behind
    from pineye.clinical import hess

    calls = []

    def failing(chart, path, stages=("preop",), **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("disk full")
        Path(path).write_bytes(b"png")

    monkeypatch.setattr(hess, "plot_hess", failing)
    fresh = tmp_path / "fresh"
    code, _, err = _cli(capsys, "hess", "--deviation", "20", "--exo", "--out", str(fresh))
    assert code == 2 and "disk full" in err and len(calls) == 2
    assert not fresh.exists()  # no half-made directory either


def test_api_cases_of_the_issue(patient_model):
    from pineye.errors import InputError, PatientFileError
    from pineye.model import variants
    from pineye.model.patient import load_patient_text
    from pineye.solvers.versions import listing_rotation
    from pineye.surgery.planning import plan
    from pineye.surgery.procedures import plan_procedure

    for patient in (3, [1, 2], Opaque(), "a\x00b"):
        with pytest.raises(InputError, match="patient (file )?must be a"):
            plan(20, "exo", patient=patient)
    for value in (HUGE, 1j, np.array([0.1, 0.2])):
        with pytest.raises(InputError, match=r"alpha \(QP regularisation\) must be a number"):
            plan(20, "exo", alpha=value)
        with pytest.raises(InputError, match=r"tone \(activation\) must be a number"):
            plan(20, "exo", tone=value)
        with pytest.raises(InputError, match=r"deviation \(prism dioptres\) must be a number"):
            plan(value, "exo")
    with pytest.raises(InputError, match="share .* must be a number in"):
        plan_procedure(20, "exo", "bilateral", share="0x10")
    with pytest.raises(InputError, match=r"abduction \(rad\) must be finite"):
        listing_rotation(float("nan"), 0.0)
    with pytest.raises(InputError, match="outside the human range"):
        variants.myopic_semi_axes(-15.0, 0.0195)  # base fine, result beyond 20 mm
    with pytest.raises(InputError, match=r"insertions \(m\) must be 1 to"):
        variants.carry_insertions(np.zeros((0, 3)), (0.012,) * 3, (0.013,) * 3)
    with pytest.raises(InputError, match=r"insertions \(m\) must be 1 to"):
        variants.carry_insertions([[1.0, 2.0]], (0.012,) * 3, (0.013,) * 3)
    with pytest.raises(InputError, match="semi_axes_m must be three numbers"):
        variants.generate_patient(semi_axes_m={"a": 0.012, "b": 0.012, "c": 0.012})
    root = ET.fromstring(REFERENCE_XML)
    next(root.iter(f"{{{NS}}}pulley")).set("xyz", "0 0 0")
    with pytest.raises(PatientFileError, match="reaches"):
        load_patient_text(ET.tostring(root, encoding="unicode"))


def test_api_cases_of_the_second_pass(tmp_path, patient_model):
    from pineye.clinical.describe import describe_patient
    from pineye.clinical.ninegaze import incomitance_report
    from pineye.errors import OutputExistsError, PatientFileError
    from pineye.interop.opensim import export_osim, import_osim, upat_v4_text
    from pineye.model import variants
    from pineye.model.patient import load_patient, load_patient_text
    from pineye.studies.assumptions import run_assumptions_study
    from pineye.studies.sensitivity import run_sensitivity_study
    from pineye.studies.validation import run_validation
    from pineye.surgery.measurements import read_measurements

    spec = variants.reference_spec("right")
    for given in (spec, str(DEFAULT_PATIENT_FILE), DEFAULT_PATIENT_FILE, None):
        assert describe_patient(given).side == "right"
    for bad in (3, patient_model.patient, "a\x00b", b"x"):
        with pytest.raises(InputError, match="describe_patient needs a|must be a non-empty path"):
            describe_patient(bad)
    out = tmp_path / "m.osim"
    export_osim(patient_model, out)
    with pytest.raises(OutputExistsError, match="already exists"):
        export_osim(patient_model, out)
    export_osim(patient_model, out, force=True)
    for bad in (dict(activations=[1j] * 6), dict(activations="abc"), dict(name="x" * 300),
                dict(tissue_damping_nms_per_rad={}), dict(wrapping="yes")):
        with pytest.raises(InputError, match="must be"):
            export_osim(patient_model, **bad)
    for bad in (None, 3, b"<x/>", tmp_path, tmp_path / "missing.osim"):
        with pytest.raises(InputError, match="OpenSim model"):
            import_osim(bad)
    with pytest.raises(InputError, match="is too long"):
        import_osim(upat_v4_text(), tmp_path / ("x" * 300 + ".urdf"))
    for bad in (b"m.csv", None, 3):
        with pytest.raises(InputError, match="measurement file must be a file path"):
            read_measurements(bad)
    for kw in (dict(growth=np.array(["centre"])), dict(name="eye\n"),
               dict(pulley_offsets_mm={"LR": "123"}), dict(insertion_mm={1: 7.0})):
        with pytest.raises(InputError, match="must be|muscle names are strings"):
            variants.generate_patient(**kw)
    with pytest.raises(InputError, match="curves must be ForceLengthCurves"):
        load_patient(curves="abc")
    with pytest.raises(InputError, match="incomitance_report"):
        incomitance_report({"deviation_pd": 20, "bogus": 1})
    with pytest.raises(InputError, match="incomitance_report"):
        incomitance_report({"kind": "exo"})
    with pytest.raises(InputError, match="is too long"):
        variants.write_patient_file(spec, tmp_path / ("x" * 300))
    with pytest.raises(InputError, match="directory"):
        variants.write_patient_file(spec, str(tmp_path / "sub") + os.sep)
    with pytest.raises(InputError, match="tone"):
        run_validation(tmp_path / "v", tone=2)
    for kw in (dict(tornado_pd=-1), dict(tornado_pd=1000), dict(tornado_eye="bogus")):
        with pytest.raises(InputError, match="tornado"):
            run_sensitivity_study(tmp_path / "s", progress=False, **kw)
    with pytest.raises(InputError, match="refraction"):
        run_assumptions_study(tmp_path / "a", refractions=(-20,))
    assert not any(tmp_path.glob("[vsa]"))
    root = ET.fromstring(REFERENCE_XML)
    lr = next(m for m in root.iter(f"{{{NS}}}muscle") if m.get("name") == "LR")
    for attr, value, needle in (("f_max", "1e308", "maximal force"),
                                ("f_max", "1e-308", "maximal force"),
                                ("tendon_slack_length", "1e-308", "tendon slack")):
        old = lr.get(attr)
        lr.set(attr, value)
        with pytest.raises(PatientFileError, match=needle):
            load_patient_text(ET.tostring(root, encoding="unicode"))
        lr.set(attr, old)
    lr.find(f"{{{NS}}}pulley").set("xyz", lr.find(f"{{{NS}}}origin").get("xyz"))
    with pytest.raises(PatientFileError, match="segment"):
        load_patient_text(ET.tostring(root, encoding="unicode"))
    (tmp_path / "loop.urdf").symlink_to(tmp_path / "loop.urdf")
    with pytest.raises(InputError, match="loop"):
        load_patient(tmp_path / "loop.urdf")
    with pytest.raises(InputError, match="loop"):  # resolve() raised RuntimeError here
        pineye.plan(20.0, "exo", patient=tmp_path / "loop.urdf")


def test_an_error_names_what_the_caller_gave():
    """plan(24.13, 'eso', alpha=62482.4) once answered about an 'abduction (rad)' the caller
    never gave: a strong regularisation leaves no comitant command, a NoSolutionError that
    names the alpha."""
    with pytest.raises(NoSolutionError, match="alpha 62482.4"):
        pineye.plan(24.13, "eso", alpha=62482.4)


def test_a_device_is_never_replaced(capsys, tmp_path):
    dev = tmp_path / "null"
    os.mknod(dev, stat.S_IFCHR | 0o600, os.makedev(1, 3))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for target in (dev, fifo):
        for force in ([], ["--force"]):
            code, _, err = _cli(capsys, "patient", "--out", str(target), *force)
            assert code == 2 and ("device" in err or "FIFO" in err)
    assert stat.S_ISCHR(os.lstat(dev).st_mode) and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "null"]


def test_plot_and_osim_never_write_through_a_symlink(capsys, tmp_path):
    victim = tmp_path / "victim"
    (tmp_path / "out.osim").symlink_to(victim)
    for force in ([], ["--force"]):
        code, _, err = _cli(capsys, "export", "--osim", str(tmp_path / "out.osim"), *force)
        assert code == 2 and "symlink" in err
    (tmp_path / "p.png").symlink_to(victim)
    code, _, err = _cli(capsys, "plan", "--deviation", "20", "--exo", "--uncertainty",
                        "--plot", str(tmp_path / "p.png"))
    assert code == 2 and "symlink" in err
    assert not victim.exists()


