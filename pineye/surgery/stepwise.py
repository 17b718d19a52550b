"""The planning steps one at a time, on the host: healthy activations (the QP by the solver
named), the pathology that explains a deviation (a comitant command or a scaled F_max), the
recession zeroing the primary-gaze deviation, and the deviations a recession leaves.

:func:`pineye.surgery.planning.plan_reference` chains them (the reference the compiled
planner is tested against, and its fallback); the measured-field fit, the procedures, the
uncertainty and the studies call them one by one. Each numerical step is a module-level
jitted kernel (:mod:`pineye.surgery.kernels`), compiled once per process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import NoSolutionError, Status
from ..model.patient import MUSCLES, PatientModel
from ..solvers.activation import DEFAULT_ALPHA, activations_holding_gaze
from ..solving import TOLERANCES
from ..units import MM, pd_from_rad, rad_from_pd
from .calibrations import default_tone
from .kernels import jit_fit_force_ratio, jit_fit_recession, jit_simulate_recessions, jit_with_force_ratio
from .pathology import FORCE_RATIO_RANGE, aligned_command, check_pathology, pathological_muscle, ratio_range_for
from .recession import RECESSION_SEARCH_RANGE_M, read_recession_fit
from .results import Deviation




# One-hot muscle selectors as constants: building them per call would dispatch small XLA
# programs on every plan.
MUSCLE_MASKS = {m: np.eye(6)[i] for i, m in enumerate(MUSCLES)}
_PRIMARY = np.eye(3)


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
    target = sign * rad_from_pd(deviation_pd)
    fit = jit_fit_force_ratio(pm.patient, jnp.asarray(activations), mask, jnp.asarray(target),
                              tuple(float(x) for x in ratio_range))
    raise_unless_fitted(fit, muscle, kind, deviation_pd, ratio_range)
    return fit, mask


def raise_unless_fitted(fit, muscle, kind, deviation_pd, ratio_range) -> None:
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
    return read_simulations(eq, angles, r)


def read_simulations(eq, angles, recessions_mm):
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
        target = sign * rad_from_pd(deviation_pd)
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
            eq, angles = jax.device_get(jit_simulate_recessions(
                pm.patient, jnp.asarray(cmd.activations), mask, np.float64(1.0), np.zeros(1),
                None))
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
