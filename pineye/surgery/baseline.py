r"""The gradient-free baseline: the same three-step pipeline solved without derivatives.

It answers "what do JAX's derivatives buy?" on the same model, patient and tolerances as
:func:`pineye.surgery.planning.plan`:

1. **activations**: the same bounded QP, solved by the same call
   (:func:`pineye.surgery.stepwise.healthy_activations`, proxsuite).
2. **pathology**: the force ratio k of the operated muscle with
   :math:`D(k) = \theta_{target}` by :func:`scipy.optimize.brentq` (bracket grown from
   k = 1 in steps of ``BRACKET_STEP`` inside ``FORCE_RATIO_RANGE``). Each D(k) is an
   equilibrium solved by :func:`scipy.optimize.root` (``method="hybr"``: MINPACK's Powell
   hybrid method, whose Jacobian is a forward-difference approximation refreshed by Broyden
   updates) on :math:`q \mapsto s\,\tau_{net}(\exp(\hat q) R_0)` (N·mm, s = 1e3), warm-started
   from the previous equilibrium; the stability of the final equilibrium is checked with a
   forward-difference Jacobian.
3. **recession**: :math:`r^* = \arg\min_r \|s\,\tau_{net}(I; p(r))\|^2` by
   :func:`scipy.optimize.minimize_scalar` (``method="bounded"``, Brent) on
   ``RECESSION_SEARCH_RANGE_M`` — the objective the gradient pipeline's Gauss-Newton
   minimises.

The torque is JAX-evaluated and jitted (``net_torque`` composed with the rotation or
recession map), but no JAX derivative is ever taken: every evaluation is one primal
net-torque evaluation, and all are counted (``torque_evaluations``).

For the work of the gradient pipeline, :func:`gradient_pipeline_work` runs
:func:`pineye.pathology.fit_force_ratio` (the planning pipeline's compiled function), which
returns its outer iterations and the equilibrium Newton iterations of all its solves. Its
unit of work is one *forward-mode torque pass*: a JVP of the net torque (value plus one
directional derivative). A torque-and-Jacobian evaluation (equilibrium Newton) is 3 passes
(one per rotation direction); an implicit-gradient step is 1 pass (the scaled muscle's
torque; the Jacobian is the Newton solve's own); a Gauss-Newton recession step is 1 pass.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize

from ..solvers.activation import DEFAULT_ALPHA
from ..solvers.equilibrium import TORQUE_TOLERANCE_NM
from .pathology import FORCE_RATIO_RANGE, horizontal_deviation
from ..model.patient import MUSCLES
from ..model.plant import net_torque
from ..model.rotations import exp_so3, orthonormalise
from .recession import RECESSION_SEARCH_RANGE_M, primary_torque_after
from ..units import MM, NMM_PER_NM, rad_from_pd
from . import arguments, stepwise
from .kernels import jit_fit_force_ratio, jit_with_force_ratio
from .results import StepInfo, total_time_s
from ..errors import PineyeError, SolverError

BRACKET_STEP = 0.25  # force-ratio step when growing the pathology bracket from k = 1
HYBR_XTOL = 1e-13  # relative step tolerance of the equilibrium root (rad of gaze at ~0.2 rad)
BRENTQ_XTOL = 1e-14  # force ratio (dimensionless)
BOUNDED_XATOL_M = 1e-13  # recession (m)
FD_STEP_RAD = 1e-7  # forward-difference step of the stability check




# ----------------------------------------------------------------------------- jitted primal


@jax.jit
def _torque_nmm_at(q, R0, activations, patient):
    """s * tau_net(exp(q^) R0) (N·mm): the equilibrium residual, no derivative taken."""
    return NMM_PER_NM * net_torque(exp_so3(q) @ R0, activations, patient)


@jax.jit
def _rotation_at(q, R0):
    return orthonormalise(exp_so3(q) @ R0)


@jax.jit
def _horizontal_deviation(R, patient):
    return horizontal_deviation(R, patient)




@jax.jit
def _primary_torque_nmm(sick, activations, mask, recession_m):
    return NMM_PER_NM * primary_torque_after(sick, activations, mask, recession_m)


class _Counter:
    def __init__(self):
        self.n = 0


def equilibrium_without_gradients(activations, patient, R0=None, counter: _Counter | None = None):
    """(R, converged) with tau_net(R) = 0 by MINPACK hybr (finite-difference Jacobian) from
    R0. Converged means |tau_net| <= TORQUE_TOLERANCE_NM, the gradient pipeline's test."""
    counter = _Counter() if counter is None else counter
    R0 = jnp.eye(3) if R0 is None else jnp.asarray(R0)

    def residual(q):
        counter.n += 1
        return np.asarray(_torque_nmm_at(jnp.asarray(q), R0, activations, patient))

    sol = optimize.root(residual, np.zeros(3), method="hybr", options={"xtol": HYBR_XTOL})
    R = _rotation_at(jnp.asarray(sol.x), R0)
    counter.n += 1
    tau = np.asarray(_torque_nmm_at(jnp.zeros(3), R, activations, patient)) / NMM_PER_NM
    ok = bool(np.all(np.isfinite(tau))) and float(np.linalg.norm(tau)) <= TORQUE_TOLERANCE_NM
    return R, ok


def stiffness_by_differences(R, activations, patient, counter: _Counter):
    """Largest eigenvalue (N·m/rad) of the symmetric part of the forward-difference torque
    Jacobian at R (< 0: stable)."""
    counter.n += 4
    tau0 = np.asarray(_torque_nmm_at(jnp.zeros(3), R, activations, patient))
    cols = [(np.asarray(_torque_nmm_at(jnp.asarray(FD_STEP_RAD * e), R, activations, patient))
             - tau0) / FD_STEP_RAD for e in np.eye(3)]
    J = np.stack(cols, axis=1) / NMM_PER_NM
    return float(np.max(np.linalg.eigvalsh(0.5 * (J + J.T))))


# ----------------------------------------------------------------------------- the pipeline


@dataclass(frozen=True)
class BaselineResult:
    """The gradient-free plan's numbers, its work and its wall times (s)."""

    deviation_pd: float
    kind: str
    muscle: str
    activations: np.ndarray
    force_ratio: float
    recession_mm: float
    pathology_torque_evaluations: int  # primal net-torque evaluations (equilibria + stability)
    pathology_equilibrium_solves: int
    recession_torque_evaluations: int
    stable: bool
    steps: dict[str, StepInfo] = field(default_factory=dict)  # step -> its wall time (s)

    @property
    def torque_evaluations(self) -> int:
        return self.pathology_torque_evaluations + self.recession_torque_evaluations

    @property
    def wall_time_s(self) -> float:
        return total_time_s(self.steps)


def baseline_plan(deviation_pd: float, kind: str = "exo", *, patient=None,
                  pulleys: str = "active", alpha: float = DEFAULT_ALPHA,
                  tone: float | None = None, solver: str = "proxsuite") -> BaselineResult:
    """The three planning steps without derivatives (module docstring). Same inputs as
    :func:`pineye.surgery.planning.plan`; raises PineyeError when a step finds no answer."""
    muscle = arguments.check_pathology_input(deviation_pd, kind, None)
    deviation_pd = float(deviation_pd)
    pm = arguments.resolve_patient(patient, pulleys)
    p = pm.patient
    mask = jnp.eye(len(MUSCLES))[MUSCLES.index(muscle)]
    times = {}

    t0 = time.perf_counter()
    act = stepwise.healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
    a = jnp.asarray(act.activations)
    t1 = time.perf_counter()
    times["activation"] = t1 - t0

    # Pathology: sign * D(k) - |target| grows with k (a stronger LR abducts, MR adducts).
    sign = 1.0 if kind == "exo" else -1.0
    target = rad_from_pd(deviation_pd)
    counter = _Counter()
    state = {"R": jnp.eye(3), "solves": 0}

    def mismatch(k):
        R, ok = equilibrium_without_gradients(a, jit_with_force_ratio(p, mask, k), state["R"],
                                              counter)
        state["solves"] += 1
        if not ok:
            raise SolverError(f"no equilibrium gaze at force ratio {k:.4g} (hybr did not "
                                f"reach {TORQUE_TOLERANCE_NM:g} N·m)")
        state["R"] = R
        return sign * float(_horizontal_deviation(R, p)) - target

    lo, hi = FORCE_RATIO_RANGE
    k_lo, f_lo = 1.0, mismatch(1.0)
    if f_lo > 0:
        raise SolverError("the healthy eye already deviates more than the target")
    k_hi = k_lo
    while True:
        k_hi = min(k_hi + BRACKET_STEP, hi)
        f_hi = mismatch(k_hi)
        if f_hi >= 0:
            break
        if k_hi >= hi:
            raise SolverError(f"no force ratio up to {hi:g} explains {deviation_pd:g} PD")
        k_lo = k_hi
    ratio = optimize.brentq(mismatch, k_lo, k_hi, xtol=BRENTQ_XTOL, rtol=4 * np.finfo(float).eps)
    # The equilibrium at the returned ratio, and its stability (the gradient fit's test).
    R_star, ok = equilibrium_without_gradients(a, jit_with_force_ratio(p, mask, ratio), state["R"],
                                               counter)
    state["solves"] += 1
    stable = ok and stiffness_by_differences(R_star, a, jit_with_force_ratio(p, mask, ratio),
                                             counter) < 0
    if not stable:
        raise SolverError(f"the equilibrium at force ratio {ratio:.6g} is not stable")
    t2 = time.perf_counter()
    times["pathology"] = t2 - t1

    sick = jit_with_force_ratio(p, mask, ratio)
    rec_counter = _Counter()

    def objective(r):
        rec_counter.n += 1
        tau = np.asarray(_primary_torque_nmm(sick, a, mask, jnp.asarray(r)))
        return float(tau @ tau)

    rlo, rhi = RECESSION_SEARCH_RANGE_M
    res = optimize.minimize_scalar(objective, bounds=(rlo, rhi), method="bounded",
                                   options={"xatol": BOUNDED_XATOL_M, "maxiter": 500})
    if not res.success or res.x >= rhi - 1e-9:
        raise SolverError(f"no recession up to {rhi / MM:g} mm corrects {deviation_pd:g} PD")
    t3 = time.perf_counter()
    times["recession"] = t3 - t2

    return BaselineResult(
        deviation_pd=deviation_pd, kind=kind, muscle=muscle,
        activations=np.asarray(act.activations), force_ratio=float(ratio),
        recession_mm=float(res.x) / MM,
        pathology_torque_evaluations=counter.n, pathology_equilibrium_solves=state["solves"],
        recession_torque_evaluations=rec_counter.n, stable=stable, steps=StepInfo.timed(times),
    )


# ----------------------------------------------------------------------------- gradient work


@dataclass(frozen=True)
class GradientWork:
    """Work of the gradient pipeline's pathology and recession steps (see module docstring)."""

    pathology_iterations: int  # outer Newton steps on k
    equilibrium_newton_iterations: int  # summed over all equilibrium solves of the fit
    equilibrium_solves: int  # one per outer step plus the final evaluation
    recession_iterations: int  # Gauss-Newton steps on r
    force_ratio: float  # the fitted force ratio (the plan's)

    @property
    def torque_passes(self) -> int:
        """Forward-mode net-torque passes: each equilibrium solve evaluates torque and
        Jacobian (3 passes) once at the start and once per Newton iteration; each outer
        step adds the implicit slope (1 pass: the scaled muscle's torque); the final
        evaluation of fit_force_ratio is one more solve; each recession step is 1 pass
        plus 1 primal for the final residual."""
        newton = 3 * (self.equilibrium_newton_iterations + self.equilibrium_solves)
        implicit = self.pathology_iterations
        return newton + implicit + self.recession_iterations + 1


def gradient_pipeline_work(patient, activations, mask, target_rad, recession_iterations: int,
                           ratio_range=FORCE_RATIO_RANGE) -> GradientWork:
    """The work of the pathology fit, as the compiled fit reports it (see module docstring)."""

    fit = jit_fit_force_ratio(patient, jnp.asarray(activations), jnp.asarray(mask),
                           jnp.asarray(target_rad))
    k = int(fit.iterations)
    return GradientWork(k, int(fit.equilibrium_iterations), k + 1, int(recession_iterations),
                        float(fit.force_ratio))
