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

Each of the three solves (the hybr equilibrium, the pathology's brentq, the recession's
bounded Brent) returns the solver protocol's :class:`~pineye.solving.SolverResult`, its
status mapped from scipy's result (converged, the evaluation limit, no further progress, a
bound of the range) and its convergence tested against :data:`~pineye.solving.TOLERANCES`
(the gradient pipeline's tolerances); a solve without an answer raises
:class:`~pineye.errors.NoSolutionError` carrying that status.

The torque is JAX-evaluated and jitted (``net_torque`` composed with the rotation or
recession map), but no JAX derivative is ever taken: every evaluation is one primal
net-torque evaluation, and all are counted (``torque_evaluations``).

For the work of the gradient pipeline, :func:`gradient_pipeline_work` runs
:func:`pineye.pathology.fit_force_ratio` (the planning pipeline's compiled function), which
returns its passes of the joint Newton on the gaze and k
(:func:`pineye.solvers.equilibrium.fit_gaze`). Its unit of work is one *forward-mode torque
pass*: a JVP of the net torque (value plus one directional derivative). Both fits are
``fit_gaze`` loops (the recession's stage 1 is its held phase): each evaluates one sweep of
4 passes (the three rotation directions and the parameter) per step taken, and one more at
the point where it stops.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize

from ..solvers.activation import DEFAULT_ALPHA
from .pathology import FORCE_RATIO_RANGE, horizontal_deviation
from ..model.patient import MUSCLES
from ..model.plant import net_torque
from ..model.rotations import exp_so3, orthonormalise
from .recession import RECESSION_SEARCH_RANGE_M, primary_torque_after
from ..units import MM, NMM_PER_NM, rad_from_pd
from . import arguments, stepwise
from .kernels import jit_fit_force_ratio, jit_with_force_ratio
from .results import StepInfo, total_time_s
from ..errors import NoSolutionError, Status
from ..solving import TOLERANCES, SolverResult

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


class BaselineEquilibriumInfo(NamedTuple):
    """``aux`` of :func:`equilibrium_without_gradients`' :class:`SolverResult`: its
    ``value`` read also as ``rotation`` (3, 3), its ``residual`` as ``residual_nm``
    (|tau_net| N·m); ``scipy_status`` is MINPACK hybr's ``status``."""

    scipy_status: int
    value_name = "rotation"
    residual_name = "residual_nm"


class BaselinePathologyInfo(NamedTuple):
    r"""``aux`` of :func:`fit_force_ratio_without_gradients`' :class:`SolverResult`: its
    ``value`` read also as ``force_ratio``, its ``residual`` as ``residual_rad``
    (:math:`|D(k) - \theta_{target}|`, rad); the equilibrium at k (``rotation``), its
    largest symmetric-stiffness eigenvalue (N·m/rad, < 0 stable), the equilibrium solves of
    the bracket and the root, and the primal torque evaluations they took."""

    rotation: np.ndarray
    max_stiffness_eigenvalue: float
    equilibrium_solves: int
    torque_evaluations: int
    value_name = "force_ratio"
    residual_name = "residual_rad"

    @property
    def stable(self) -> bool:
        return self.max_stiffness_eigenvalue < 0


class BaselineRecessionInfo(NamedTuple):
    r"""``aux`` of :func:`fit_recession_without_gradients`' :class:`SolverResult`: its
    ``value`` read also as ``recession_m`` (m of sclera), its ``residual`` as
    ``residual_nm`` (:math:`|\tau_{net}(I; p(r^*))|`, N·m: the minimum of what it drives
    toward zero, not zero in general: one unknown, three torque components); the torque
    evaluations it took."""

    torque_evaluations: int
    value_name = "recession_m"
    residual_name = "residual_nm"


def _hybr_status(sol, residual, tolerance) -> Status:
    """The protocol's status of a MINPACK hybr root (scipy ``status``: 1 xtol met, 2 the
    evaluation limit, 3-5 no further progress): CONVERGED where the residual meets the
    pipeline's own tolerance, whatever hybr's reason to stop."""
    if not np.isfinite(residual) or not np.all(np.isfinite(sol.x)):
        return Status.DIVERGED
    if residual <= tolerance:
        return Status.CONVERGED
    return Status.MAX_ITERATIONS if sol.status == 2 else Status.STAGNATED


def equilibrium_without_gradients(activations, patient, R0=None,
                                  counter: _Counter | None = None) -> SolverResult:
    """tau_net(R) = 0 by MINPACK hybr (finite-difference Jacobian) from R0, as a
    :class:`SolverResult`: ``value`` R (3, 3), ``residual`` |tau_net(R)| (N·m),
    ``iterations`` hybr's residual evaluations, status CONVERGED where the residual is at
    most ``TOLERANCES.torque_nm`` (the gradient pipeline's test), else MAX_ITERATIONS
    (hybr's evaluation limit), STAGNATED (hybr stopped making progress) or DIVERGED
    (non-finite)."""
    counter = _Counter() if counter is None else counter
    R0 = jnp.eye(3) if R0 is None else jnp.asarray(R0)

    def residual(q):
        counter.n += 1
        return np.asarray(_torque_nmm_at(jnp.asarray(q), R0, activations, patient))

    sol = optimize.root(residual, np.zeros(3), method="hybr", options={"xtol": HYBR_XTOL})
    R = _rotation_at(jnp.asarray(sol.x), R0)
    counter.n += 1
    tau = np.asarray(_torque_nmm_at(jnp.zeros(3), R, activations, patient)) / NMM_PER_NM
    norm = float(np.linalg.norm(tau))
    status = _hybr_status(sol, norm, TOLERANCES.torque_nm)
    return SolverResult(R, int(status), int(sol.nfev), norm,
                        BaselineEquilibriumInfo(int(sol.status)))


def stiffness_by_differences(R, activations, patient, counter: _Counter):
    """Largest eigenvalue (N·m/rad) of the symmetric part of the forward-difference torque
    Jacobian at R (< 0: stable)."""
    counter.n += 4
    tau0 = np.asarray(_torque_nmm_at(jnp.zeros(3), R, activations, patient))
    cols = [(np.asarray(_torque_nmm_at(jnp.asarray(FD_STEP_RAD * e), R, activations, patient))
             - tau0) / FD_STEP_RAD for e in np.eye(3)]
    J = np.stack(cols, axis=1) / NMM_PER_NM
    return float(np.max(np.linalg.eigvalsh(0.5 * (J + J.T))))


def fit_force_ratio_without_gradients(activations, patient, mask, target_rad: float,
                                      sign: float, deviation_pd: float) -> SolverResult:
    r"""The force ratio k with :math:`s\,D(k) = \theta_{target}` (s = +1 exo, -1 eso) by
    brentq on a bracket grown from k = 1 (module docstring), each D(k) an equilibrium of
    :func:`equilibrium_without_gradients` warm-started from the last. A
    :class:`SolverResult`: ``value`` k, ``residual`` :math:`|s D(k) - \theta_{target}|`
    (rad) at the equilibrium re-solved at k, ``iterations`` brentq's. CONVERGED when brentq
    converged, the residual is at most ``TOLERANCES.force_ratio_rad`` (the gradient fit's
    test) and the equilibrium at k is stable; otherwise :class:`NoSolutionError` (``solver``
    "baseline_force_ratio") with AT_BOUND (no k in [1, FORCE_RATIO_RANGE[1]] explains the
    target), INNER_FAILED (an equilibrium did not converge), MAX_ITERATIONS (brentq's
    limit or the residual above the tolerance) or UNSTABLE."""
    counter = _Counter()
    state = {"R": jnp.eye(3), "solves": 0}

    def solve(k):
        eq = equilibrium_without_gradients(activations, jit_with_force_ratio(patient, mask, k),
                                           state["R"], counter)
        state["solves"] += 1
        if eq.status != Status.CONVERGED:
            raise NoSolutionError(
                f"no equilibrium gaze at force ratio {k:.4g}: hybr {Status(eq.status).message} "
                f"(|tau| = {eq.residual:.2e} N·m, tolerance {TOLERANCES.torque_nm:g} N·m)",
                status=Status.INNER_FAILED, solver="baseline_force_ratio", value=float(k))
        state["R"] = eq.rotation
        return eq

    def mismatch(k):
        return sign * float(_horizontal_deviation(solve(k).rotation, patient)) - target_rad

    lo, hi = FORCE_RATIO_RANGE
    k_lo, f_lo = 1.0, mismatch(1.0)
    if f_lo > 0:
        raise NoSolutionError("the healthy eye already deviates more than the target: the "
                              "baseline searches force ratios from 1 up",
                              status=Status.AT_BOUND, solver="baseline_force_ratio",
                              value=deviation_pd, bound=1.0)
    k_hi = k_lo
    while True:
        k_hi = min(k_hi + BRACKET_STEP, hi)
        f_hi = mismatch(k_hi)
        if f_hi >= 0:
            break
        if k_hi >= hi:
            raise NoSolutionError(f"no force ratio up to {hi:g} explains {deviation_pd:g} PD",
                                  status=Status.AT_BOUND, solver="baseline_force_ratio",
                                  value=deviation_pd, bound=hi)
        k_lo = k_hi
    ratio, root = optimize.brentq(mismatch, k_lo, k_hi, xtol=BRENTQ_XTOL,
                                  rtol=4 * np.finfo(float).eps, full_output=True, disp=False)
    # The equilibrium at the returned ratio, and its stability (the gradient fit's test).
    eq = solve(ratio)
    sick = jit_with_force_ratio(patient, mask, ratio)
    eig = stiffness_by_differences(eq.rotation, activations, sick, counter)
    residual = abs(sign * float(_horizontal_deviation(eq.rotation, patient)) - target_rad)
    if not (root.converged and residual <= TOLERANCES.force_ratio_rad):
        status = Status.MAX_ITERATIONS
    elif not eig < 0:
        status = Status.UNSTABLE
    else:
        status = Status.CONVERGED
    fit = SolverResult(float(ratio), int(status), int(root.iterations), residual,
                       BaselinePathologyInfo(np.asarray(eq.rotation), eig, state["solves"],
                                             counter.n))
    if status != Status.CONVERGED:
        raise NoSolutionError(f"the baseline's force ratio {status.message} at k = "
                              f"{ratio:.6g} (|D - target| = {residual:.2e} rad, largest "
                              f"stiffness eigenvalue {eig:.3g} N·m/rad)", status=status,
                              solver="baseline_force_ratio", value=deviation_pd)
    return fit


def fit_recession_without_gradients(sick, activations, mask,
                                    deviation_pd: float) -> SolverResult:
    r""":math:`r^* = \arg\min_r \|s\,\tau_{net}(I; p(r))\|^2` on ``RECESSION_SEARCH_RANGE_M``
    by bounded Brent (module docstring). A :class:`SolverResult`: ``value`` r* (m),
    ``residual`` :math:`|\tau_{net}(I; p(r^*))|` (N·m), ``iterations`` Brent's. Status
    CONVERGED (Brent met its x tolerance ``BOUNDED_XATOL_M`` inside the range); otherwise
    :class:`NoSolutionError` (``solver`` "baseline_recession") with AT_BOUND (r* at the top
    of the range: no recession in it corrects the deviation), MAX_ITERATIONS (Brent's limit)
    or DIVERGED (a non-finite torque)."""
    counter = _Counter()

    def objective(r):
        counter.n += 1
        tau = np.asarray(_primary_torque_nmm(sick, activations, mask, jnp.asarray(r)))
        return float(tau @ tau)

    rlo, rhi = RECESSION_SEARCH_RANGE_M
    res = optimize.minimize_scalar(objective, bounds=(rlo, rhi), method="bounded",
                                   options={"xatol": BOUNDED_XATOL_M, "maxiter": 500})
    residual = float(np.sqrt(res.fun)) / NMM_PER_NM
    if not (np.isfinite(residual) and np.isfinite(res.x)):
        status = Status.DIVERGED
    elif res.x >= rhi - 1e-9:
        status = Status.AT_BOUND
    elif not res.success:
        status = Status.MAX_ITERATIONS
    else:
        status = Status.CONVERGED
    fit = SolverResult(float(res.x), int(status), int(res.nit), residual,
                       BaselineRecessionInfo(counter.n))
    if status != Status.CONVERGED:
        raise NoSolutionError(f"the baseline's recession {status.message}: no recession up to "
                              f"{rhi / MM:g} mm corrects {deviation_pd:g} PD"
                              if status == Status.AT_BOUND else
                              f"the baseline's recession {status.message} (r = "
                              f"{res.x / MM:.6g} mm)", status=status, solver="baseline_recession",
                              value=deviation_pd, bound=rhi / MM)
    return fit


# ----------------------------------------------------------------------------- the pipeline


@dataclass(frozen=True)
class BaselineResult:
    """The gradient-free plan's numbers, its work and its wall times (s); ``pathology`` and
    ``recession`` are the two solves' :class:`SolverResult` (k; r* in m)."""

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
    pathology: SolverResult | None = None
    recession: SolverResult | None = None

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
    :func:`pineye.surgery.planning.plan`; raises :class:`NoSolutionError` (with the
    failing solve's status) when a step finds no answer."""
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
    fit = fit_force_ratio_without_gradients(a, p, mask, rad_from_pd(deviation_pd), sign,
                                            deviation_pd)
    t2 = time.perf_counter()
    times["pathology"] = t2 - t1

    rec = fit_recession_without_gradients(jit_with_force_ratio(p, mask, fit.force_ratio), a,
                                          mask, deviation_pd)
    t3 = time.perf_counter()
    times["recession"] = t3 - t2

    return BaselineResult(
        deviation_pd=deviation_pd, kind=kind, muscle=muscle,
        activations=np.asarray(act.activations), force_ratio=fit.force_ratio,
        recession_mm=rec.recession_m / MM,
        pathology_torque_evaluations=fit.torque_evaluations,
        pathology_equilibrium_solves=fit.equilibrium_solves,
        recession_torque_evaluations=rec.torque_evaluations, stable=fit.stable,
        steps=StepInfo.timed(times), pathology=fit, recession=rec,
    )


# ----------------------------------------------------------------------------- gradient work


@dataclass(frozen=True)
class GradientWork:
    """Work of the gradient pipeline's pathology and recession steps (see module docstring)."""

    pathology_iterations: int  # joint Newton steps on (gaze, k) (fit_gaze)
    equilibrium_newton_iterations: int  # the fit's torque sweeps' steps (the same count)
    recession_iterations: int  # the recession fit's steps (its held phase's and joint ones)
    force_ratio: float  # the fitted force ratio (the plan's)

    @property
    def torque_passes(self) -> int:
        """Forward-mode net-torque passes: each sweep of a ``fit_gaze`` loop evaluates the
        torque, its rotation Jacobian (3 passes) and its parameter derivative (1), once per
        step and once more where it stops, for the force ratio and for the recession."""
        return 4 * (self.equilibrium_newton_iterations + 1) + 4 * (self.recession_iterations + 1)


def gradient_pipeline_work(patient, activations, mask, target_rad, recession_iterations: int,
                           ratio_range=FORCE_RATIO_RANGE) -> GradientWork:
    """The work of the pathology fit, as the compiled fit reports it (see module docstring)."""

    fit = jit_fit_force_ratio(patient, jnp.asarray(activations), jnp.asarray(mask),
                           jnp.asarray(target_rad))
    k = int(fit.iterations)
    return GradientWork(k, int(fit.equilibrium_iterations), int(recession_iterations),
                        float(fit.force_ratio))
