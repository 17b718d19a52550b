"""The surgical plan: activations -> pathology -> recession, and the what-if simulation.

``plan(deviation_pd=25, kind="exo")`` runs the three inverse problems (healthy activations,
pathology from the measured deviation, recession) on a patient and returns a :class:`Plan`
(plain dataclasses, JSON-serialisable). The numerical steps are jitted once per process and
shared by every call (patients are pytrees, muscles are one-hot masks, targets are arrays:
nothing re-traces between calls).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..solvers.activation import (DEFAULT_ALPHA, ActivationResult, activations_holding_gaze,
                                  check_tone)
from ..solvers.boxqp import ACTIVE_SET_STEPS
from ..solvers.result import TOLERANCES
from .pathology import (DEFAULT_PATHOLOGY, FORCE_RATIO_RANGE,
                        aligned_command, check_pathology, pathological_muscle,
                        ratio_range_for)
from ..model.forcelaw import check_force_law, force_law_name, with_force_law
from ..model.objective import check_objective, objective_name, with_objective
from ..model.paths import check_paths, paths_name, with_paths
from ..model.patient import MUSCLES, PULLEYS, PatientModel, load_patient
from .kernels import (jit_fit_force_ratio, jit_fit_recession, jit_recession_chord, jit_simulate_recessions,
                      jit_with_force_ratio)
from .operations import GRID_MM, on_grid, recession_cap_mm
from .recession import RECESSION_SEARCH_RANGE_M, read_recession_fit
from ..units import MM, pd_from_rad
from ..errors import InputError, NoSolutionError, Status
from ..options import ModelOptions, model_options
from ..records import Record
from ..checks import choice, number, optional_number, text, user_path

KINDS = {"exo": "LR", "eso": "MR"}
MAX_DEVIATION_PD = 100.0  # 45 deg: beyond any horizontal strabismus treated by recession




# One-hot muscle selectors as constants: building them per call would dispatch small XLA
# programs on every plan.
MUSCLE_MASKS = {m: np.eye(6)[i] for i, m in enumerate(MUSCLES)}
_PRIMARY = np.eye(3)


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class Deviation(Record):
    """A gaze deviation in clinical units: + horizontal = exo (abducted), + vertical = hyper
    (elevated), + torsion = excyclo (extorted).

    Attributes: ``horizontal_pd`` (prism dioptres, 100 tan of the angle), ``vertical_pd``
    (PD), ``torsion_deg`` (degrees).
    """

    horizontal_pd: float
    vertical_pd: float
    torsion_deg: float

    @classmethod
    def from_angles(cls, angles_rad) -> "Deviation":
        h, v, t = (float(x) for x in np.asarray(angles_rad))
        return cls(float(pd_from_rad(h)), float(pd_from_rad(v)), math.degrees(t))


@dataclass(frozen=True)
class StepInfo(Record):
    """One step of a plan: its solver's ``iterations`` and its ``wall_time_s`` (s; None
    where the step ran inside one compiled program, whose time is the program's)."""

    iterations: int
    wall_time_s: float | None


@dataclass(frozen=True)
class Plan(Record):
    """A one-muscle recession plan (:func:`plan`, :func:`pineye.plan_measured`): the eye, the
    pathology that explains its deviation, the recession that corrects it, and what it
    leaves. Clinical units (mm of sclera, PD, deg) as the names say; forces in N, torques in
    N·m. ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes:

    - ``patient``: the patient file (path) or the bundled eye's name; ``side``: "right" or
      "left"; ``kind``: "exo" or "eso"; ``muscle``: the recessed muscle (LR for exo, MR for
      eso); ``deviation_pd``: the primary-gaze deviation planned for (PD, > 0);
      ``pulleys``: "active" or "fixed".
    - ``healthy_activations``: muscle -> activation in [0, 1] holding primary gaze in the
      healthy eye (order MUSCLES); ``activation_residual_torque_nm``: the torque that QP
      leaves (3 components, N·m); ``activation_kkt_residual``: its KKT residual
      (dimensionless); ``qp_solver``, ``alpha`` (QP regularisation, dimensionless), ``tone``
      (planning tone, activation) and ``tone_source`` (where the tone came from).
    - ``force_ratio``: the fitted multiple of ``pathology_muscle``'s nominal F_max (1.0 for
      a comitant pathology); ``fitted_f_max_n``: that muscle's F_max after the fit (N).
    - ``recession_mm``: the exact recession r* zeroing the primary-gaze deviation (mm of
      sclera, along the globe); ``recession_chord_mm``: the straight distance the insertion
      moves (mm); ``rounded_recession_mm``: r* on the 0.5 mm surgical grid, within the cap
      (mm); ``residual`` and ``rounded_residual``: the :class:`Deviation` the exact and the
      rounded recession leave; ``cap_mm``: the safety cap (mm); ``exceeds_cap``: r* >
      cap; ``residual_at_cap``: the deviation left at the cap (None within it);
      ``advice``: the plan in one sentence.
    - ``steps``: step name -> {"iterations", "wall_time_s"} (:class:`StepInfo`; s);
      ``wall_time_s``: the whole plan (s).
    - ``pathology``: "comitant", "overacting" or "paretic"
      (:mod:`pineye.surgery.pathology`); ``pathology_muscle``: the muscle whose F_max is
      scaled (None: comitant); ``innervation_offset_deg`` and
      ``innervation_vertical_offset_deg``: the comitant command's abduction (exo +) and
      elevation (hyper +) offsets (deg; 0 otherwise; the vertical one is fitted only from a
      measured field); ``patient_activations``: muscle -> the command the patient's eye
      receives in primary gaze once aligned (activation); ``preop_activations``: the
      command it receives before surgery (comitant: the horizontal recti's for primary gaze
      + offset, the cyclovertical muscles' for its own position, :mod:`pineye.model.innervation`;
      a strength pathology: the same as ``patient_activations``).
    - ``force_law``, ``objective``, ``paths``: the model's muscle force law, activation
      objective and muscle paths (:mod:`pineye.model.forcelaw`, ``objective``, ``paths``).
    """

    patient: str
    side: str
    kind: str
    muscle: str
    deviation_pd: float
    pulleys: str
    healthy_activations: dict[str, float]
    activation_residual_torque_nm: list[float]
    activation_kkt_residual: float
    qp_solver: str
    alpha: float
    tone: float
    tone_source: str
    force_ratio: float
    fitted_f_max_n: float
    recession_mm: float
    recession_chord_mm: float
    rounded_recession_mm: float
    rounded_residual: Deviation
    residual: Deviation
    cap_mm: float
    exceeds_cap: bool
    residual_at_cap: Deviation | None
    advice: str
    steps: dict[str, dict] = field(default_factory=dict)
    wall_time_s: float = 0.0
    pathology: str = DEFAULT_PATHOLOGY
    pathology_muscle: str | None = None
    innervation_offset_deg: float = 0.0
    patient_activations: dict[str, float] = field(default_factory=dict)
    force_law: str = ""
    innervation_vertical_offset_deg: float = 0.0
    objective: str = ""
    paths: str = ""
    preop_activations: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Simulation(Record):
    """What a given recession leaves (:func:`simulate`) in the eye whose pathology explains
    ``deviation_pd``. ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes: ``patient``, ``kind``, ``muscle`` (as in :class:`Plan`); ``deviation_pd``:
    the measured primary deviation (PD); ``recession_mm``: the recession simulated (mm of
    sclera); ``recession_chord_mm``: the insertion's straight displacement (mm);
    ``force_ratio``: the fitted F_max multiple (1.0 comitant); ``before`` and ``after``: the
    primary-gaze :class:`Deviation` of the unoperated and the operated eye; ``cap_mm``: the
    safety cap (mm); ``exceeds_cap``: always False (a recession beyond the cap is refused);
    ``pathology``, ``pathology_muscle``, ``innervation_offset_deg`` (deg, exo +),
    ``force_law``, ``objective``, ``paths``: as in :class:`Plan`.
    """

    patient: str
    kind: str
    muscle: str
    deviation_pd: float
    recession_mm: float
    recession_chord_mm: float
    force_ratio: float
    before: Deviation
    after: Deviation
    cap_mm: float
    exceeds_cap: bool
    pathology: str = DEFAULT_PATHOLOGY
    pathology_muscle: str | None = None
    innervation_offset_deg: float = 0.0
    force_law: str = ""
    objective: str = ""
    paths: str = ""


# ----------------------------------------------------------------------------- inputs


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


@lru_cache(maxsize=32)
def _cached_patient(path: str, mtime: float, pulleys: str) -> PatientModel:
    return load_patient(path, pulleys=pulleys)


def resolve_patient(patient=None, pulleys: str = "active", force_law: str | None = None,
                    objective: str | None = None, paths: str | None = None) -> PatientModel:
    """A PatientModel from None (bundled default), a path (str or os.PathLike), or a
    PatientModel (anything else is an InputError); ``force_law``
    ("lti"/"hill", default: the model's own) switches its muscle force law, ``objective``
    ("activation"/"recruitment", default: the model's own) its activation objective
    (:mod:`pineye.model.objective`), ``paths`` ("straight"/"wrapped", default: the model's
    own) its muscle paths (:mod:`pineye.model.paths`)."""
    pm = _resolve_patient(patient, pulleys)
    if force_law is not None and force_law_name(pm.patient) != check_force_law(force_law):
        pm = dataclasses.replace(pm, patient=with_force_law(pm.patient, force_law))
    if objective is not None and objective_name(pm.patient) != check_objective(objective):
        pm = dataclasses.replace(pm, patient=with_objective(pm.patient, objective))
    if paths is not None and paths_name(pm.patient) != check_paths(paths):
        pm = dataclasses.replace(pm, patient=with_paths(pm.patient, paths))
    return pm


def _resolve_patient(patient=None, pulleys: str = "active") -> PatientModel:
    if isinstance(patient, PatientModel):
        choice(pulleys, "pulleys", PULLEYS)
        if pulleys == "fixed" and patient.pulleys != "fixed":
            return dataclasses.replace(patient, patient=patient.patient.with_fixed_pulleys(),
                                       pulleys="fixed")
        return patient
    choice(pulleys, "pulleys", PULLEYS)
    from ..model.patient import DEFAULT_PATIENT_FILE

    path = user_path(patient, "patient") if patient is not None else DEFAULT_PATIENT_FILE
    try:
        mtime, key = path.stat().st_mtime, str(path.resolve())
    except (OSError, ValueError, RuntimeError):  # RuntimeError: resolve() of a symlink loop
        mtime, key = -1.0, str(path)  # let the loader raise its clear error
    return _cached_patient(key, mtime, pulleys)


def check_solver_input(alpha, tone, solver) -> tuple[float, float, str]:
    """alpha (QP regularisation, >= 0, dimensionless), tone (activation in [0, 1]; None =
    :func:`default_tone`) and the QP solver name, checked; returns them as floats and str."""
    from ..solvers.activation import check_qp_parameters

    tone = default_tone() if tone is None else tone
    return (*check_qp_parameters(alpha, tone), text(solver, "solver", 40))


def check_pathology_input(deviation_pd, kind: str, muscle: str | None) -> str:
    """Validate a deviation and its direction; return the muscle to fit and operate."""
    choice(kind, "kind ('exo' = exotropia, 'eso' = esotropia)", tuple(KINDS))
    pd = number(deviation_pd, "deviation (prism dioptres)")
    if pd <= 0:
        raise InputError(
            f"deviation must be a positive number of prism dioptres (got {pd:g}); give its "
            "direction with kind='exo'/'eso' (--exo/--eso)"
        )
    if pd > MAX_DEVIATION_PD:
        raise InputError(
            f"a {pd:g} PD deviation is beyond {MAX_DEVIATION_PD:g} PD (45 deg): not a "
            "horizontal strabismus this model plans"
        )
    expected = KINDS[kind]
    if muscle is not None and not isinstance(muscle, str):
        raise InputError(f"muscle must be one of {', '.join(MUSCLES)}, got {muscle!r}")
    muscle = expected if muscle is None else muscle.upper()
    if not isinstance(muscle, str) or muscle not in MUSCLES:
        raise InputError(f"unknown muscle {muscle!r}; muscles are {', '.join(MUSCLES)}")
    if muscle != expected:
        other = "exotropia" if kind == "exo" else "esotropia"
        raise InputError(
            f"{other} is planned on the {expected} (its force explains the deviation and its "
            f"recession corrects it); recessing {muscle} would not correct an {other}"
        )
    return muscle


def check_recession_mm(recession_mm, muscle: str, cap_mm: float) -> float:
    """A given recession (mm) as a float: finite, non-negative and within the cap."""
    r = number(recession_mm, "recession (mm of sclera)", 0.0)
    if r > cap_mm:
        raise InputError(
            f"a {r:g} mm {muscle} recession exceeds the {cap_mm:g} mm safety cap; raise the cap "
            "explicitly (cap_mm / --cap) to simulate it"
        )
    return r


# ----------------------------------------------------------------------------- steps


def healthy_activations(pm: PatientModel, *, alpha=DEFAULT_ALPHA, tone=None,
                        solver="proxsuite"):
    """a_healthy: the activations holding primary gaze in the healthy eye."""
    tone = default_tone() if tone is None else tone
    return activations_holding_gaze(_PRIMARY, pm.patient, alpha=alpha, tone=tone,
                                    solver=solver)


def fit_pathology(pm: PatientModel, activations, muscle: str, kind: str, deviation_pd: float,
                  ratio_range=FORCE_RATIO_RANGE):
    """The fitted force ratio of ``muscle`` (raises PineyeError when none explains it)."""
    mask = MUSCLE_MASKS[muscle]
    sign = 1.0 if kind == "exo" else -1.0
    target = sign * math.atan(deviation_pd / 100.0)
    fit = jit_fit_force_ratio(pm.patient, jnp.asarray(activations), mask, jnp.asarray(target),
                              tuple(float(x) for x in ratio_range))
    _raise_unless_fitted(fit, muscle, kind, deviation_pd, ratio_range)
    return fit, mask


def _raise_unless_fitted(fit, muscle, kind, deviation_pd, ratio_range) -> None:
    """The NoSolutionError of a force-ratio fit that is not CONVERGED (none if it is)."""
    status = fit.status_of()
    if status == Status.CONVERGED:
        return
    reached = abs(float(pd_from_rad(float(fit.deviation_rad))))
    lo, hi = ratio_range
    if status == Status.AT_BOUND:
        raise NoSolutionError(
            f"no {muscle} force between {lo:g} and {hi:g} x nominal explains a "
            f"{deviation_pd:g} PD {'exo' if kind == 'exo' else 'eso'}tropia in this eye "
            f"(the largest it explains is {reached:.1f} PD); the deviation is not a "
            f"one-muscle force imbalance in this model",
            status=status, solver="force_ratio", value=deviation_pd, bound=reached)
    raise NoSolutionError(
        f"the pathology fit for {deviation_pd:g} PD did not converge to a stable "
        f"equilibrium gaze (stopped at {reached:.1f} PD after {int(fit.iterations)} steps)",
        status=status, solver="force_ratio", value=deviation_pd, bound=reached)


def fit_planned_recession(pm: PatientModel, activations, mask, force_ratio, muscle: str,
                          deviation_pd: float, pathology_mask=None):
    """(RecessionFit, r* in mm) for the eye with its fitted pathology; PineyeError when no
    recession in the search range zeroes the primary-gaze torque (NoSolutionError)."""
    sick = jit_with_force_ratio(pm.patient, mask if pathology_mask is None else pathology_mask,
                                force_ratio)
    rec = jit_fit_recession(sick, jnp.asarray(activations), mask)
    r_mm, why = read_recession_fit(rec)
    if why is not None:
        raise NoSolutionError(f"{muscle} recession for {deviation_pd:g} PD in this eye: {why}",
                              status=rec.status_of(), solver="recession", value=deviation_pd,
                              bound=RECESSION_SEARCH_RANGE_M[1] / MM)
    return rec, r_mm


def simulate_recessions(pm: PatientModel, activations, mask, force_ratio, recessions_mm,
                        pathology_mask=None):
    """Deviations after each of three recessions (mm) of the masked muscle, in the eye with
    its fitted pathology (``pathology_mask``: the muscle carrying ``force_ratio``, default
    the recessed one); NoSolutionError names a recession that leaves no stable gaze."""
    r = np.asarray(recessions_mm, dtype=float)
    eq, angles = jit_simulate_recessions(pm.patient, jnp.asarray(activations), mask,
                                      jnp.asarray(force_ratio), jnp.asarray(r * MM),
                                      None if pathology_mask is None
                                      else jnp.asarray(pathology_mask))
    return _read_simulations(eq, angles, r)


def _read_simulations(eq, angles, recessions_mm):
    """Deviations from the equilibria after each recession (mm), or the NoSolutionError
    naming the first that leaves no stable gaze."""
    angles = np.asarray(angles)
    ok = np.asarray(eq.converged) & np.asarray(eq.stable) & np.all(np.isfinite(angles), axis=1)
    out = []
    for k, value in enumerate(recessions_mm):
        if not ok[k]:
            raise NoSolutionError(
                f"after a {value:g} mm recession the eye has no stable equilibrium gaze "
                "in this model", status=Status.UNSTABLE, solver="equilibrium", value=float(value))
        out.append(Deviation.from_angles(angles[k]))
    return out


def simulate_recession(pm: PatientModel, activations, mask, force_ratio, recession_mm,
                       pathology_mask=None):
    """Equilibrium deviation after recessing the masked muscle (model with its pathology)."""
    return simulate_recessions(pm, activations, mask, force_ratio, [recession_mm] * 3,
                               pathology_mask)[0]


@dataclass(frozen=True)
class PathologyModel:
    """How the model explains a deviation: the command the patient's eye receives in primary
    gaze, and the muscle (if any) whose F_max is scaled by ``force_ratio``."""

    pathology: str
    muscle: str | None  # the muscle carrying force_ratio (None: comitant)
    force_ratio: float
    activations: np.ndarray  # (6,) command of the patient's eye in primary gaze
    offset_rad: float  # comitant: abduction offset of the command (exo +)
    iterations: int
    pathology_mask: np.ndarray  # one-hot of ``muscle`` (the operated muscle's for comitant)
    vertical_offset_rad: float = 0.0  # comitant: elevation offset of the command (hyper +)
    # comitant: the unoperated eye's command (the whole command for primary gaze + offset,
    # where its cyclovertical share is its own position's); ``activations`` is the aligned
    # eye's, which the recession fits hold (pineye.model.innervation). None: the same.
    preop_activations: np.ndarray | None = None

    @property
    def unoperated_activations(self) -> np.ndarray:
        return self.activations if self.preop_activations is None else self.preop_activations


def comitant_command(pm: PatientModel, offset_rad: float, *, alpha, tone, solver,
                     vertical_offset_rad: float = 0.0):
    """The healthy twin's command holding abduction ``offset_rad`` and elevation
    ``vertical_offset_rad`` (the comitant patient's primary-gaze command)."""
    from ..solvers.versions import listing_rotation

    R = listing_rotation(float(offset_rad), float(vertical_offset_rad), float(pm.patient.side))
    return activations_holding_gaze(jnp.asarray(R), pm.patient, alpha=alpha, tone=tone,
                                    solver=solver)


def explain_deviation(pm: PatientModel, healthy, muscle: str, kind: str, deviation_pd: float,
                      pathology: str, *, alpha, tone, solver) -> PathologyModel:
    """The pathology of kind ``pathology`` that explains the deviation (primary gaze)."""
    check_pathology(pathology)
    sign = 1.0 if kind == "exo" else -1.0
    carrier = pathological_muscle(pathology, muscle)
    if carrier is None:
        # The command of the healthy twin for gaze + offset; the QP's residual torque (alpha
        # trades torque for effort) leaves the unoperated eye ~1e-4 PD short of the offset, so
        # the offset is iterated until the eye's primary-gaze equilibrium is the measured
        # deviation (dD/d offset ~ 1: a fixed-point iteration converges in a few steps).
        target = sign * math.atan(deviation_pd / 100.0)
        offset, iterations = target, 0
        mask = MUSCLE_MASKS[muscle]
        for _ in range(TOLERANCES.max_iterations):
            if not abs(offset) < math.pi / 2:  # the command would be beyond +-90 deg
                raise NoSolutionError(
                    f"no comitant command explains {deviation_pd:g} PD with alpha {alpha:g}, "
                    f"tone {tone:g}: the eye falls short of the commanded gaze by more than "
                    "the command's range (+-90 deg) allows", status=Status.MAX_ITERATIONS,
                    solver="comitant", value=deviation_pd)
            cmd = comitant_command(pm, offset, alpha=alpha, tone=tone, solver=solver)
            iterations += int(cmd.iterations or 0)
            eq, angles = jit_simulate_recessions(pm.patient, jnp.asarray(cmd.activations), mask,
                                                 jnp.asarray(1.0), jnp.zeros(1), None)
            if not (bool(eq.converged[0]) and bool(eq.stable[0])):
                raise NoSolutionError(
                    f"the comitant command for {deviation_pd:g} PD leaves the eye with no "
                    "stable equilibrium gaze", status=Status.INNER_FAILED, solver="comitant",
                    value=deviation_pd)
            error = float(angles[0, 0]) - target
            if abs(error) <= TOLERANCES.comitant_rad:
                break
            offset -= error
        else:
            raise NoSolutionError(
                f"the comitant command for {deviation_pd:g} PD did not converge "
                f"(off by {pd_from_rad(error):.2g} PD)", status=Status.MAX_ITERATIONS, solver="comitant",
                value=deviation_pd)
        # The command the recession fits hold is the one the eye receives once aligned:
        # the horizontal recti's for gaze + offset, the cyclovertical muscles' for primary
        # gaze (its own position; pineye.model.innervation).
        aligned = aligned_command(np.asarray(cmd.activations), np.asarray(healthy))
        return PathologyModel(pathology, None, 1.0, aligned, offset, iterations, mask,
                              preop_activations=np.asarray(cmd.activations))
    fit, mask = fit_pathology(pm, healthy, carrier, kind, deviation_pd,
                              ratio_range_for(pathology))
    return PathologyModel(pathology, carrier, float(fit.force_ratio), np.asarray(healthy), 0.0,
                          int(fit.iterations), mask)


# ----------------------------------------------------------------------------- public API


def plan(deviation_pd: float, kind: str = "exo", *, muscle: str | None = None, patient=None,
         cap_mm: float | None = None, options: ModelOptions | None = None,
         **option_keywords) -> Plan:
    """Plan a one-muscle recession for a horizontal deviation (activations, pathology, recession).

    deviation_pd: the measured primary-gaze deviation (prism dioptres, > 0); kind: "exo" or
    "eso"; muscle: LR for exo, MR for eso (the default); patient: a patient file path, a
    PatientModel, or None for the bundled emmetropic eye; cap_mm: the safety cap (default
    per muscle from data/surgical_caps.csv); tone: the planning tone, or calibration: a
    calibration file from ``pineye calibrate`` (default: the shipped calibration; the Plan
    records the tone and its source); pathology: "comitant" (default), "overacting" or
    "paretic" (:mod:`pineye.surgery.pathology`); force_law: "lti" or "hill" (default: the
    patient model's, :mod:`pineye.model.forcelaw`); objective: "activation" or "recruitment"
    (default: the patient model's, :mod:`pineye.model.objective`).
    the patient model's, :mod:`pineye.model.paths`).

    ``options``: a :class:`pineye.options.ModelOptions` holding those choices (pulleys,
    pathology, force_law, objective, paths, tone, calibration, alpha, solver: its defaults
    are the ones above); each may also be given as a keyword, which overrides it.
    """
    t_start = time.perf_counter()
    opts = model_options(options, **option_keywords)
    tone, tone_source = resolve_tone(opts.tone, opts.calibration)
    alpha, tone, solver = check_solver_input(opts.alpha, tone, opts.solver)
    muscle = check_pathology_input(deviation_pd, kind, muscle)
    pathology = opts.pathology
    deviation_pd = float(deviation_pd)
    cap = recession_cap_mm(muscle, cap_mm)
    pm = resolve_patient(patient, opts.pulleys, opts.force_law, opts.objective, opts.paths)

    result = None
    if solver == "proxsuite":
        result = plan_compiled(pm, muscle, kind, deviation_pd, cap, pathology, alpha=alpha,
                               tone=tone, tone_source=tone_source, t_start=t_start)
    if result is None:
        result = plan_reference(pm, muscle, kind, deviation_pd, cap, pathology, alpha=alpha,
                                tone=tone, tone_source=tone_source, solver=solver,
                                t_start=t_start)
    if result.exceeds_cap:  # beyond the cap: is the dose still monotone in the deviation?
        act = healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
        check_dose_response(pm, act, result, pathology, alpha=alpha, tone=tone, solver=solver)
    return result


def plan_reference(pm: PatientModel, muscle: str, kind: str, deviation_pd: float, cap: float,
                   pathology: str, *, alpha: float, tone: float, tone_source: str,
                   solver: str = "proxsuite", t_start: float | None = None) -> Plan:
    """The plan by the host pipeline, step by step: the activation QPs solved by ``solver``
    (proxsuite: the reference), each step one compiled kernel; the reference the compiled
    planner (:func:`plan_compiled`) is tested against, and its fallback. Inputs checked
    (as :func:`plan` checks them)."""
    t_start = time.perf_counter() if t_start is None else t_start
    t0 = time.perf_counter()
    act = healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
    t1 = time.perf_counter()
    path = explain_deviation(pm, act.activations, muscle, kind, deviation_pd, pathology,
                             alpha=alpha, tone=tone, solver=solver)
    steps = {"activation": StepInfo(int(act.iterations or 0), t1 - t0).to_dict(),
             "pathology": StepInfo(path.iterations, time.perf_counter() - t1).to_dict()}
    return plan_for_pathology(pm, act, path, muscle, kind, deviation_pd, cap, alpha=alpha,
                              tone=tone, tone_source=tone_source, steps=steps, t_start=t_start)


# The deviation step of the dose-response check: the smallest step of a clinical prism bar.
DOSE_RESPONSE_STEP_PD = 1.0


def check_dose_response(pm: PatientModel, act, result: Plan, pathology: str, *, alpha, tone,
                        solver) -> None:
    """NoSolutionError when the model's recession no longer grows with the deviation at
    ``result``: the eye explained for ``DOSE_RESPONSE_STEP_PD`` more deviation, recessed by
    the plan's r*, must keep some of that deviation (dr*/dD = -G_D / G_r > 0, G the
    post-operative deviation). Where it does not, the recessed muscle has lost most of its
    moment arm (its insertion is recessed towards the point where its straight line of pull
    passes through the globe's centre) and the post-operative position is set by the other
    muscles' command: the model has no monotone answer there. Checked for plans beyond the
    cap (the model's large recessions)."""
    step = DOSE_RESPONSE_STEP_PD
    d2 = result.deviation_pd + step
    if d2 > MAX_DEVIATION_PD:
        d2, step = result.deviation_pd - step, -step
    mask = MUSCLE_MASKS[result.muscle]
    path2 = explain_deviation(pm, act.activations, result.muscle, result.kind, d2, pathology,
                              alpha=alpha, tone=tone, solver=solver)
    after = simulate_recessions(pm, path2.activations, mask, path2.force_ratio,
                                [result.recession_mm] * 3, path2.pathology_mask)[0]
    sign = 1.0 if result.kind == "exo" else -1.0
    if not sign * after.horizontal_pd * step > 0:
        from ..model.insertions import recessed
        from ..model.plant import muscle_state

        state = muscle_state(jnp.eye(3), jnp.zeros(6), recessed(
            pm.patient, jnp.asarray(mask), result.recession_mm * MM))
        i = MUSCLES.index(result.muscle)
        arm, arm0 = (abs(float(np.asarray(s.moment_arm)[i, 1])) / MM for s in (
            state, muscle_state(jnp.eye(3), jnp.zeros(6), pm.patient)))
        raise NoSolutionError(
            f"{result.deviation_pd:g} PD is beyond this model's range for a {result.muscle} "
            f"recession ({force_law_name(pm.patient)} force law): after the "
            f"{result.recession_mm:.2f} mm it needs, {d2:g} PD would need no more (the "
            f"recession no longer grows with the deviation: the recessed {result.muscle}'s "
            f"moment arm is {arm:.1f} mm of its {arm0:.1f} mm)",
            status=Status.INFEASIBLE, solver="dose_response", value=result.deviation_pd,
            bound=result.recession_mm)


def _run_plan_program(pm, muscle, kind, deviation_pd, cap, pathology, alpha, tone,
                      extra_mm=(0.0, 0.0)):
    """(the program's result on the host, the pathology it explained) of
    :func:`pineye.surgery.planner.plan_program`, or (result, None) when a QP failed its KKT
    test in JAX; raises the pathology's NoSolutionError."""
    import jax

    from .planner import jit_plan_program

    mask = MUSCLE_MASKS[muscle]
    carrier = pathological_muscle(pathology, muscle)
    carrier_mask = MUSCLE_MASKS[carrier or muscle]
    sign = 1.0 if kind == "exo" else -1.0
    target = sign * math.atan(deviation_pd / 100.0)
    out = jax.device_get(jit_plan_program(
        pm.patient, target, mask, carrier_mask, np.asarray(ratio_range_for(pathology)),
        float(cap), float(alpha), float(tone), np.asarray(extra_mm, dtype=float) * MM,
        comitant=carrier is None))
    fit = out.pathology
    if not bool(out.healthy_qp_ok) or (carrier is None and not bool(fit.qp_ok)):
        return out, None  # proxsuite decides
    status = fit.status_of()
    if carrier is None:
        if status != Status.CONVERGED:
            if status == Status.INNER_FAILED:
                raise NoSolutionError(
                    f"the comitant command for {deviation_pd:g} PD leaves the eye with no "
                    "stable equilibrium gaze", status=status, solver="comitant",
                    value=deviation_pd)
            raise NoSolutionError(
                f"no comitant command explains {deviation_pd:g} PD with alpha {alpha:g}, "
                f"tone {tone:g}: the fit did not converge (off by "
                f"{pd_from_rad(float(fit.deviation_rad) - target):.2g} PD)",
                status=status, solver="comitant", value=deviation_pd)
        return out, PathologyModel(pathology, None, 1.0, np.asarray(out.patient_activations),
                                   float(fit.value), int(fit.iterations), mask,
                                   preop_activations=np.asarray(out.unoperated_activations))
    _raise_unless_fitted(fit, carrier, kind, deviation_pd, ratio_range_for(pathology))
    return out, PathologyModel(pathology, carrier, float(fit.value),
                               np.asarray(out.healthy_activations), 0.0, int(fit.iterations),
                               carrier_mask)


def plan_compiled(pm: PatientModel, muscle: str, kind: str, deviation_pd: float, cap: float,
                  pathology: str, *, alpha: float, tone: float, tone_source: str,
                  t_start: float | None = None) -> Plan | None:
    """The plan by the compiled planner (:mod:`pineye.surgery.planner`: one XLA program, the
    activation QPs solved in JAX), or None when a QP of the plan fails its KKT test in JAX
    (the caller then plans with :func:`plan_reference`, proxsuite). Raises the
    NoSolutionError of the first step whose status is not CONVERGED, as the reference does.
    Inputs checked (as :func:`plan` checks them)."""
    t_start = time.perf_counter() if t_start is None else t_start
    t0 = time.perf_counter()
    out, path = _run_plan_program(pm, muscle, kind, deviation_pd, cap, pathology, alpha, tone)
    t1 = time.perf_counter()
    if path is None:
        return None
    r_mm, why = read_recession_fit(out.recession)
    if why is not None:
        raise NoSolutionError(f"{muscle} recession for {deviation_pd:g} PD in this eye: {why}",
                              status=out.recession.status_of(), solver="recession",
                              value=deviation_pd, bound=RECESSION_SEARCH_RANGE_M[1] / MM)
    simulated_mm = [float(x) / MM for x in out.simulated_m[:3]]
    residual, rounded_residual, capped = _read_simulations(
        jax.tree.map(lambda x: x[:3], out.equilibria), out.angles_rad[:3], simulated_mm)
    exceeds = bool(out.exceeds_cap)
    act = ActivationResult(np.asarray(out.healthy_activations),
                           np.asarray(out.healthy_residual_torque_nm), float(out.healthy_kkt),
                           "proxsuite", float(alpha), float(tone), ACTIVE_SET_STEPS,
                           objective_name(pm.patient))
    steps = {"activation": {"iterations": ACTIVE_SET_STEPS, "wall_time_s": None},
             "pathology": {"iterations": path.iterations, "wall_time_s": None},
             "recession": {"iterations": int(out.recession.iterations), "wall_time_s": None},
             "simulation": {"iterations": 3, "wall_time_s": None},
             "program": {"iterations": 1, "wall_time_s": t1 - t0}}
    return _assemble_plan(pm, act, path, muscle, kind, deviation_pd, cap, alpha=alpha,
                          tone=tone, tone_source=tone_source, steps=steps, t_start=t_start,
                          r_mm=r_mm, chord_mm=float(out.recession_chord_m) / MM,
                          rounded=simulated_mm[1], residual=residual,
                          rounded_residual=rounded_residual,
                          at_cap=capped if exceeds else None, exceeds=exceeds,
                          recession_iterations=int(out.recession.iterations))


def plan_for_pathology(pm: PatientModel, act, path: PathologyModel, muscle: str, kind: str,
                       deviation_pd: float, cap: float, *, alpha: float, tone: float,
                       tone_source: str, steps: dict, t_start: float) -> Plan:
    """The recession plan (r*, its 0.5 mm option, the what-ifs, the advice) for the eye whose
    deviation ``path`` explains: :func:`plan`'s steps after the pathology, shared with the
    plan fitted to a measured field (:mod:`pineye.surgery.fit`). ``act`` is the healthy
    activations' ActivationResult; ``steps`` the timings so far (extended here)."""
    mask = MUSCLE_MASKS[muscle]
    ratio = path.force_ratio
    t2 = time.perf_counter()
    rec, r_mm = fit_planned_recession(pm, path.activations, mask, ratio, muscle,
                                      deviation_pd, path.pathology_mask)
    t3 = time.perf_counter()
    chord_mm = float(jit_recession_chord(pm.patient, mask, rec.recession_m)) / MM
    exceeds = r_mm > cap
    rounded = on_grid(r_mm, cap)
    residual, rounded_residual, capped = simulate_recessions(
        pm, path.activations, mask, ratio, [r_mm, rounded, cap if exceeds else r_mm],
        path.pathology_mask)
    at_cap = capped if exceeds else None
    t4 = time.perf_counter()
    steps = {**steps,
             "recession": StepInfo(int(rec.iterations), t3 - t2).to_dict(),
             "simulation": StepInfo(3, t4 - t3).to_dict()}
    return _assemble_plan(pm, act, path, muscle, kind, deviation_pd, cap, alpha=alpha,
                          tone=tone, tone_source=tone_source, steps=steps, t_start=t_start,
                          r_mm=r_mm, chord_mm=chord_mm, rounded=rounded, residual=residual,
                          rounded_residual=rounded_residual, at_cap=at_cap, exceeds=exceeds,
                          recession_iterations=int(rec.iterations))


def _assemble_plan(pm, act, path, muscle, kind, deviation_pd, cap, *, alpha, tone,
                   tone_source, steps, t_start, r_mm, chord_mm, rounded, residual,
                   rounded_residual, at_cap, exceeds, recession_iterations) -> Plan:
    """The Plan record (advice, units) from a plan's computed values (either planner)."""
    ratio = path.force_ratio
    if exceeds:
        advice = (
            f"The {r_mm:.1f} mm {muscle} recession this deviation needs exceeds the {cap:g} mm "
            f"cap: one-muscle surgery cannot correct it. At the cap "
            f"{at_cap.horizontal_pd:+.1f} PD would remain; consider a two-muscle procedure "
            f"(bilateral {muscle} recession, or recess-resect)."
        )
    else:
        advice = (f"Recess {muscle} {rounded:.1f} mm (0.5 mm grid); the model predicts "
                  f"{rounded_residual.horizontal_pd:+.2f} PD remaining.")
    return Plan(
        patient=pm.name if pm.path is None else str(pm.path),
        side=pm.side,
        kind=kind,
        muscle=muscle,
        deviation_pd=deviation_pd,
        pulleys=pm.pulleys,
        healthy_activations={m: float(a) for m, a in zip(MUSCLES, act.activations)},
        activation_residual_torque_nm=[float(x) for x in act.residual_torque_nm],
        activation_kkt_residual=act.kkt_residual,
        qp_solver=act.solver,
        alpha=alpha,
        tone=tone,
        tone_source=tone_source,
        force_ratio=ratio,
        fitted_f_max_n=float(np.asarray(pm.patient.f_max)[
            MUSCLES.index(path.muscle or muscle)]) * ratio,
        recession_mm=r_mm,
        recession_chord_mm=chord_mm,
        rounded_recession_mm=rounded,
        rounded_residual=rounded_residual,
        residual=residual,
        cap_mm=cap,
        exceeds_cap=exceeds,
        residual_at_cap=at_cap,
        advice=advice,
        steps=steps,
        wall_time_s=time.perf_counter() - t_start,
        pathology=path.pathology,
        pathology_muscle=path.muscle,
        innervation_offset_deg=math.degrees(path.offset_rad),
        innervation_vertical_offset_deg=math.degrees(path.vertical_offset_rad),
        patient_activations={m: float(a) for m, a in zip(MUSCLES, path.activations)},
        preop_activations={m: float(a) for m, a in zip(MUSCLES, path.unoperated_activations)},
        force_law=force_law_name(pm.patient),
        objective=objective_name(pm.patient),
        paths=paths_name(pm.patient),
    )


def simulate(recession_mm: float, deviation_pd: float, kind: str = "exo", *,
             muscle: str | None = None, patient=None, cap_mm: float | None = None,
             options: ModelOptions | None = None, **option_keywords) -> Simulation:
    """What-if: the deviation left by a given recession (mm of sclera) of the eye whose
    pathology explains ``deviation_pd``. A recession beyond the cap is refused. ``options``
    and the option keywords as in :func:`plan`."""
    opts = model_options(options, **option_keywords)
    tone, _ = resolve_tone(opts.tone, opts.calibration)
    alpha, tone, solver = check_solver_input(opts.alpha, tone, opts.solver)
    muscle = check_pathology_input(deviation_pd, kind, muscle)
    pathology = opts.pathology
    cap = recession_cap_mm(muscle, cap_mm)
    r = check_recession_mm(recession_mm, muscle, cap)
    pm = resolve_patient(patient, opts.pulleys, opts.force_law, opts.objective, opts.paths)
    mask = MUSCLE_MASKS[muscle]
    path = None
    if solver == "proxsuite":  # the compiled planner's pathology and what-if (as plan's)
        out, path = _run_plan_program(pm, muscle, kind, float(deviation_pd), cap, pathology,
                                      alpha, tone, (0.0, r))
        if path is not None:  # 'before': the unoperated eye under its own command
            pick = np.array([5, 4])
            before, after = _read_simulations(jax.tree.map(lambda x: x[pick], out.equilibria),
                                              out.angles_rad[pick], [0.0, r])
    if path is None:
        act = healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
        path = explain_deviation(pm, act.activations, muscle, kind, float(deviation_pd),
                                 pathology, alpha=alpha, tone=tone, solver=solver)
        _, after, _ = simulate_recessions(pm, path.activations, mask, path.force_ratio,
                                          [0.0, r, r], path.pathology_mask)
        before = simulate_recessions(pm, path.unoperated_activations, mask, path.force_ratio,
                                     [0.0, 0.0, 0.0], path.pathology_mask)[0]
    return Simulation(
        patient=pm.name if pm.path is None else str(pm.path),
        kind=kind,
        muscle=muscle,
        deviation_pd=float(deviation_pd),
        recession_mm=r,
        recession_chord_mm=float(jit_recession_chord(pm.patient, mask, jnp.asarray(r * MM))) / MM,
        force_ratio=path.force_ratio,
        before=before,
        after=after,
        cap_mm=cap,
        exceeds_cap=False,
        pathology=pathology,
        pathology_muscle=path.muscle,
        innervation_offset_deg=math.degrees(path.offset_rad),
        force_law=force_law_name(pm.patient),
        objective=objective_name(pm.patient),
        paths=paths_name(pm.patient),
    )
