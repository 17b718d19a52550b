r"""Activations holding a gaze: a bounded quadratic programme.

At a fixed gaze R the net torque is affine in the activations, :math:`\tau = A a + b`
(:func:`pineye.plant.activation_torque_map`). The activations holding that gaze are

.. math:: a^* = \arg\min_{0 \le a \le 1}\; \| s(A a + b) \|^2 + \alpha \|a - a_t(R)\|^2,

with torques scaled to N·mm (:math:`s = 10^3`) so that the two terms are commensurate. As a
QP: :math:`\tfrac12 a^T H a + g^T a` with :math:`H = 2(s^2 A^T A + \alpha I)`,
:math:`g = 2 (s^2 A^T b - \alpha a_t)` (:func:`qp_matrices`, the one place (H, g) is formed,
for proxsuite here and for the batched JAX path of :mod:`pineye.surgery.batch`).

The tone target :math:`a_t(R)` is the patient's activation objective
(:mod:`pineye.model.objective`): ``"activation"``, a uniform tone :math:`t\mathbf 1` (the
shipped objective, below), or ``"recruitment"``, the population drive of motoneurons
recruited linearly in eye position, :math:`t\rho(\theta_i/\Theta)`, equal to t in
primary gaze and graded over the whole range. :func:`gaze_qp` gives (A, b, a_t) of a gaze.

``tone`` t = 0 is the pure least-activation problem,
:math:`\min_a \|\tau_{net}\|^2 + \alpha\|a\|^2`. It leaves the muscles nearly silent in
primary gaze (activations ~0.001-0.01 in the reference eye, because the small passive
tensions almost balance each other), whereas real extraocular muscles co-contract tonically:
horizontal-rectus tensions of ~8-12 g are measured even 15 deg out of the muscle's field
(Collins 1975). Without tonic activation a stronger F_max has almost nothing to scale, and
no plausible pathology explains a deviation, so planning uses ``DEFAULT_TONE = 0.10``: the
least-squares change from a uniform tone of 0.10 that holds the gaze (0.10 is the upper end
of the 0.05-0.10 minimum-norm primary-gaze activations derived by pineye for the UPAT
geometry of Filip, Stanev & Moustakas 2018, arXiv:1807.07332; it gives ~14 g in each
horizontal rectus in primary gaze).
The tone is a named global parameter of the planning pipeline (and the one that issue
calibration may fit); activation studies can set it to 0.

Why ``DEFAULT_ALPHA = 1e-3`` (N·mm)^2: six muscles and three torque components leave a
three-dimensional family of exact solutions, and alpha only picks the least-activation one.
At the optimum :math:`A^T r = -\alpha a / s^2` for the residual r; with singular values of
sA of ~10 N·mm and activations ~0.1 this leaves a residual torque of ~1e-5 N·mm, i.e. a gaze
error of ~1e-6 rad: the regulariser selects, it does not trade torque against effort.
A larger alpha (e.g. 1 to 100) is a modelling choice for effort-minimising studies and is
accepted; the result always reports the residual torque it leaves.

Solvers: proxsuite's dense solver with native box constraints and tight tolerances (its
default 1e-5 returns wrong activations on many realistic problems); any other back-end of
:mod:`qpsolvers` through ``solver=``.
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import exported
import jax
import jax.numpy as jnp
import numpy as np

from ..model.objective import tone_target
from ..model.plant import activation_torque_map, muscle_state
from ..units import NMM_PER_NM
from ..errors import InputError, SolverError

from ..choices import ALPHA_RANGE, DEFAULT_ALPHA  # noqa: F401  1e-3 (N·mm)^2; (0, 1e6)
from ..checks import check_qp_parameters, check_tone  # noqa: F401  (the validators, re-exported)
DEFAULT_TONE = 0.10
TORQUE_SCALE = NMM_PER_NM  # solve in N·mm
PROXSUITE_EPS_ABS = 1e-12
# A back-end's answer is accepted when its KKT residual (scaled units) is below this.
KKT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ActivationResult:
    """The activations holding a gaze and how well they hold it (SI units)."""

    activations: np.ndarray  # (6,) in [0, 1], order of pineye.patient.MUSCLES
    residual_torque_nm: np.ndarray  # (3,) head frame, A a + b at the solution
    kkt_residual: float  # max |projected gradient| of the QP at the solution (N·mm units)
    solver: str
    alpha: float
    tone: float
    iterations: int | None = None
    objective: str = "activation"  # the tone target's kind (pineye.model.objective)




#: A(R), b(R) of one gaze (jitted once per process; shared with the activation studies).
jit_torque_map = jax.jit(activation_torque_map)


def gaze_qp(R, patient, tone):
    """(A, b, a_t) of the activation QP at rotation R: the torque map (N·m per unit
    activation, N·m) and the tone target (6,) of the patient's activation objective."""
    A, b = activation_torque_map(R, patient)
    arm0 = muscle_state(jnp.eye(3), jnp.ones(6), patient).moment_arm
    return A, b, tone_target(R, tone, patient.objective, arm0)


jit_gaze_qp = exported.program(gaze_qp, "gaze_qp")  # jitted; exported: pineye.exported


def qp_matrices(A, b, alpha: float, tone=0.0):
    """(H, g) of the scaled QP for tau = A a + b (A in N·m per unit activation): the one
    function forming them, numpy in, numpy out (proxsuite) or jax in, jax out (batched,
    traceable). ``tone`` is the tone target a_t: a scalar t (uniform) or a (6,) vector."""
    xp = np if isinstance(A, np.ndarray) else jnp
    As = TORQUE_SCALE * xp.asarray(A)
    bs = TORQUE_SCALE * xp.asarray(b)
    n = As.shape[1]
    H = 2.0 * (As.T @ As + alpha * xp.eye(n))
    g = 2.0 * (As.T @ bs - alpha * tone * xp.ones(n))
    return H, g


def kkt_residual(H, g, x, lower=0.0, upper=1.0) -> float:
    """Violation of the box-QP optimality conditions: |x - clip(x - grad, lower, upper)|_inf."""
    grad = H @ x + g
    return float(np.max(np.abs(x - np.clip(x - grad, lower, upper))))


def _solve_proxsuite(H, g, x0=None):
    import proxsuite

    n = H.shape[0]
    qp = proxsuite.proxqp.dense.QP(n, 0, 0, True)
    qp.settings.eps_abs = PROXSUITE_EPS_ABS
    qp.settings.eps_rel = 0.0
    qp.settings.verbose = False
    if x0 is not None:
        qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
    qp.init(H, g, None, None, None, None, None, np.zeros(n), np.ones(n))
    if x0 is not None:
        qp.solve(np.asarray(x0, dtype=float), None, None)
    else:
        qp.solve()
    return np.array(qp.results.x), int(qp.results.info.iter)


# Tight settings for the iterative back-ends (their defaults stop at ~1e-5, which is not an
# answer to this problem: see the KKT test below).
_QPSOLVERS_SETTINGS = {
    # proxqp through qpsolvers is proxsuite's dense solver: the same 1e-12 tolerance as the
    # direct call (its 1e-5 default returns activations the KKT check rejects).
    "proxqp": dict(eps_abs=1e-12, eps_rel=0.0, max_iter=100000, verbose=False),
    "osqp": dict(eps_abs=1e-12, eps_rel=0.0, max_iter=200000, polishing=True, verbose=False),
    "clarabel": dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, verbose=False),
    "piqp": dict(eps_abs=1e-12, eps_rel=0.0, verbose=False),
    "highs": dict(),
}


def _solve_qpsolvers(H, g, solver: str):
    import qpsolvers

    if solver not in qpsolvers.available_solvers:
        raise SolverError(
            f"QP solver {solver!r} is not installed; available: "
            f"{', '.join(sorted(qpsolvers.available_solvers))}"
        )
    n = H.shape[0]
    import scipy.sparse as sp

    sparse = solver in ("osqp", "clarabel", "highs", "scs", "piqp")
    P = sp.csc_matrix(H) if sparse else H
    x = qpsolvers.solve_qp(P, g, lb=np.zeros(n), ub=np.ones(n), solver=solver,
                           **_QPSOLVERS_SETTINGS.get(solver, {}))
    if x is None:
        raise SolverError(f"QP solver {solver} found no solution")
    return np.asarray(x, dtype=float), None


def solve_activation_qp(A, b, *, alpha: float = DEFAULT_ALPHA, tone: float = DEFAULT_TONE,
                        solver: str = "proxsuite", x0=None, target=None,
                        objective: str = "activation") -> ActivationResult:
    """Solve the bounded activation QP for tau = A a + b (see module docstring). ``target``:
    the tone target a_t (6,) of a non-uniform ``objective`` (default: the uniform ``tone``)."""
    alpha, tone = check_qp_parameters(alpha, tone)
    if not isinstance(solver, str):
        raise InputError(f"solver must be a QP solver name, got {solver!r}")
    A, b = np.asarray(A, dtype=float), np.asarray(b, dtype=float)
    target = tone if target is None else np.asarray(target, dtype=float)
    H, g = qp_matrices(A, b, alpha, target)
    if solver == "proxsuite":
        x, iters = _solve_proxsuite(H, g, x0)
    else:
        x, iters = _solve_qpsolvers(H, g, solver)
    if not np.all(np.isfinite(x)):
        raise SolverError(f"QP solver {solver} returned non-finite activations")
    x = np.clip(x, 0.0, 1.0)
    kkt = kkt_residual(H, g, x)
    if kkt > KKT_TOLERANCE * max(1.0, float(np.max(np.abs(g)))):
        raise SolverError(
            f"QP solver {solver} returned activations with KKT residual {kkt:.2e}: not optimal"
        )
    residual = np.asarray(A) @ x + np.asarray(b)
    return ActivationResult(x, residual, kkt, solver, float(alpha), float(tone), iters,
                            objective)


def activations_holding_gaze(R, patient, *, alpha: float = DEFAULT_ALPHA,
                             tone: float = DEFAULT_TONE, solver: str = "proxsuite",
                             x0=None) -> ActivationResult:
    """The activations (6,) that hold the globe at rotation R (see module docstring)."""
    from ..checks import rotation
    from ..model.patient import Patient, PatientModel

    R = rotation(R, "R (globe rotation)")
    if isinstance(patient, PatientModel):
        patient = patient.patient
    if not isinstance(patient, Patient):
        raise InputError(f"patient must be a Patient (or PatientModel), got {type(patient).__name__}")
    alpha, tone = check_qp_parameters(alpha, tone)
    A, b, target = jit_gaze_qp(R, patient, tone)
    return solve_activation_qp(A, b, alpha=alpha, tone=tone, solver=solver, x0=x0,
                               target=target, objective=patient.objective.name)


# ----------------------------------------------------------------------------- sensitivity

#: An activation within this of a bound (0 or 1) is on its bound (the QP's active set).
ACTIVE_BOUND_TOLERANCE = 1e-9


def activation_tangent(R, dR, activations, patient, alpha: float = DEFAULT_ALPHA,
                       tone=DEFAULT_TONE):
    r"""The derivative :math:`da^*` of the QP's activations (module docstring) when the held
    rotation R moves by dR (a tangent of R, (3, 3); e.g. a JVP of a rotation-valued
    function), at the solution ``activations`` (6,) of that QP, by the implicit function
    theorem on its KKT conditions.

    With the active set held (activations within ``ACTIVE_BOUND_TOLERANCE`` of 0 or 1 stay
    there; a degenerate bound, whose multiplier vanishes, makes the true derivative one-sided
    and this is its interior branch), the free activations F satisfy
    :math:`(H a + g)_F = 0`, so :math:`da_F = -H_{FF}^{-1} (dH\, a + dg)_F` with (H, g) of
    :func:`qp_matrices` formed from :func:`gaze_qp` (the torque map and the objective's tone
    target a_t(R)) and (dH, dg) their forward-mode derivative along dR:
    :math:`dH = 2 s^2 (dA^T A + A^T dA)`, :math:`dg = 2 (s^2 (dA^T b + A^T db) - \alpha\, da_t)`.
    A uniform tone target is constant and drops out; a gaze-graded one (the recruitment
    objective) does not, and it is what selects the solution in the torque's null space.
    Pure JAX (jit, vmap); units: per unit of whatever parameter dR is the derivative in.
    """

    def hessian_and_gradient(R_):
        A, b, target = gaze_qp(R_, patient, tone)
        return qp_matrices(A, b, alpha, target)

    (H, g), (dH, dg) = jax.jvp(hessian_and_gradient, (R,), (dR,))
    n = H.shape[0]
    rhs = dH @ activations + dg
    free = ((activations > ACTIVE_BOUND_TOLERANCE)
            & (activations < 1.0 - ACTIVE_BOUND_TOLERANCE)).astype(H.dtype)
    P = jnp.diag(free)
    M = P @ H @ P + jnp.eye(n) - P
    return -jnp.linalg.solve(M, free * rhs)
