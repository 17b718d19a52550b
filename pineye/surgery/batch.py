r"""Batched planning: many virtual patients planned at once (``jax.vmap`` over Patient pytrees).

A batch is one :class:`pineye.patient.Patient` whose array leaves carry a leading axis of
length n (a "stacked" patient). The three inverse problems (healthy activations, pathology
from the measured deviation, recession) run on it as in :func:`pineye.surgery.planning.plan`,
with the same solvers and tolerances:

1. activations: the torque maps :math:`(A_i, b_i)` at primary gaze and the QP data
   :math:`H_i = 2(s^2 A_i^T A_i + \alpha I)`, :math:`g_i = 2(s^2 A_i^T b_i - \alpha a_{t,i})`
   (:func:`pineye.activation.qp_matrices`, N·mm) for all patients in one vmapped call.
   ``qp="batched"`` (default) then solves the n box QPs at once (:func:`box_qp`: the
   unconstrained minimiser :math:`x_i = -H_i^{-1} g_i` (Cholesky), then a few primal
   active-set steps for the muscles at a bound; H is positive definite, so the QP is strictly
   convex), which the KKT test of :func:`pineye.activation.solve_activation_qp` confirms; any
   patient whose solution fails the test is solved by that function (proxsuite).
   ``qp="loop"`` solves every QP with :func:`~pineye.activation.solve_activation_qp` one by
   one (proxsuite has no batched solver with box constraints), exactly as a single plan;
2. pathology: ``vmap(fit_force_ratio)`` — every patient's Newton iteration on the force
   ratio k of the operated muscle, each equilibrium Newton solve batched too;
3. recession: ``vmap(fit_recession)`` — Gauss-Newton on r* (m of sclera) per patient;
4. simulation: the equilibrium after recessing each patient's muscle by its r*, as the
   check that the plan leaves a stable, (nearly) straight eye.

Under ``vmap`` a ``while_loop`` runs until its slowest lane has converged; finished lanes
are frozen (their state is selected, not updated), so each patient's answer is the one a
single plan gives, up to floating-point reassociation of the batched arithmetic.

Virtual patients (:func:`virtual_patients`) perturb the reference eye by independent normal
deviates (clipped to +-3 SD) of the six parameters of the sensitivity study, with its
standard deviations and its rules (``data/sensitivity_parameters.csv``, read by
:func:`pineye.studies.sensitivity.load_parameters`): eye size (isotropic: semi-axes and
insertions scaled by 1 + s, origins and pulleys stay in the orbit), the operated muscle's
insertion moved along the sclera (mm, + = posterior: the recession path), its pulley moved
vertically (mm), its tendon slack length scaled, the passive force scale (all muscles)
scaled, and the antagonist's maximal force scaled. For exotropia the operated muscle is the
LR, so these are exactly the study's LR parameters.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from typing import NamedTuple

from ..solvers.activation import (DEFAULT_ALPHA, KKT_TOLERANCE, gaze_qp, qp_matrices,
                                  solve_activation_qp)
from ..solvers.equilibrium import equilibrium, equilibrium_without_tangent
from ..solvers.versions import listing_rotation_array
from .pathology import fit_force_ratio, with_force_ratio
from ..model.innervation import composed_command
from ..model.patient import MUSCLES, Patient
from ..model.rotations import fick_from_rotation
from .recession import fit_recession, recessed, recession_chord
from ..model.perturbations import ANTAGONIST, OPERATED, PARAMETER_NAMES as PERTURBED_PARAMETERS, \
    default_sd, perturbed_patient
from ..model.physical import physical_problems
from ..units import MM, pd_from_rad
from .planning import default_tone
from ..errors import PineyeError, InputError

CLIP_SD = 3.0  # perturbations beyond 3 SD are not a plausible patient of the cohort




# ----------------------------------------------------------------------------- pytrees


def stack_patients(patients) -> Patient:
    """One stacked Patient (leading axis n) from a sequence of n patients."""
    patients = list(patients)
    if not patients:
        raise InputError("no patients to stack")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *patients)


def batch_size(patients: Patient) -> int:
    return int(patients.f_max.shape[0])


def patient_at(patients: Patient, i: int) -> Patient:
    """Patient i of a stacked batch (an ordinary, unbatched Patient)."""
    return jax.tree.map(lambda x: x[i], patients)


_perturbed_batch = jax.jit(jax.vmap(perturbed_patient, in_axes=(None, 0, None, None)))


@dataclass(frozen=True)
class VirtualCohort:
    """n virtual patients: the stacked Patient, their deviations and the perturbations."""

    patients: Patient  # stacked, leading axis n
    deviations_pd: np.ndarray  # (n,) measured deviation, PD (> 0)
    kind: str  # "exo" or "eso"
    deltas: np.ndarray  # (n, 6) perturbations, order PERTURBED_PARAMETERS (fractions; m)
    seed: int
    physical: np.ndarray  # (n,) bool: passes :func:`physical_patients`

    @property
    def size(self) -> int:
        return int(self.deviations_pd.shape[0])


def virtual_patients(base: Patient, n: int, *, kind: str = "exo", seed: int = 0,
                     deviation_range_pd=(15.0, 35.0), sd: dict | None = None) -> VirtualCohort:
    """n virtual patients around ``base``: normal perturbations with the SDs of ``sd``
    (default :func:`default_sd`), clipped to +-CLIP_SD, and deviations drawn uniformly in
    ``deviation_range_pd`` (PD)."""
    if kind not in OPERATED:
        raise InputError(f"kind must be 'exo' or 'eso', got {kind!r}")
    n = int(n)
    if n < 1:
        raise InputError(f"a batch needs at least one patient, got n={n}")
    lo, hi = (float(v) for v in deviation_range_pd)
    if not (0.0 < lo <= hi <= 100.0):
        raise InputError(f"deviation range must lie in (0, 100] PD, got {deviation_range_pd}")
    sd = default_sd() if sd is None else {**default_sd(), **sd}
    sd_vec = np.array([float(sd[p]) for p in PERTURBED_PARAMETERS])
    if not np.all(np.isfinite(sd_vec)) or np.any(sd_vec < 0):
        raise InputError(f"standard deviations must be finite and >= 0, got {sd}")
    rng = np.random.default_rng(seed)
    z = np.clip(rng.standard_normal((n, len(PERTURBED_PARAMETERS))), -CLIP_SD, CLIP_SD)
    deltas = z * sd_vec
    deviations = rng.uniform(lo, hi, size=n)
    operated = OPERATED[kind]
    patients = _perturbed_batch(base, jnp.asarray(deltas), muscle_mask(operated),
                                muscle_mask(ANTAGONIST[operated]))
    return VirtualCohort(patients, deviations, kind, deltas, int(seed),
                         physical_patients(patients))


def physical_patients(patients: Patient) -> np.ndarray:
    """(n,) bool: the checks every patient passes (:mod:`pineye.model.physical`: the loader's,
    over the +-30 deg field), vectorised over a stacked batch."""
    return np.array([p is None for p in physical_problems(patients)])


def muscle_mask(muscle: str):
    """The one-hot (6,) selector of ``muscle``."""
    return jnp.eye(len(MUSCLES))[MUSCLES.index(muscle)]


# ----------------------------------------------------------------------------- compiled core


def _recession_with_chord(patient, sick, activations, mask):
    rec = fit_recession(sick, activations, mask)
    return rec, recession_chord(patient, mask, rec.recession_m)


def _residual_after(sick, activations, mask, recession_m):
    """Equilibrium angles (rad; horizontal + = abduction) after recessing by recession_m."""
    eq = equilibrium(activations, recessed(sick, mask, recession_m), jnp.eye(3))
    h, v, t = fick_from_rotation(eq.rotation)
    angles = jnp.array([sick.side * h, v, sick.side * t])
    return angles, eq.converged & eq.stable & jnp.all(jnp.isfinite(angles))


ACTIVE_SET_STEPS = 6  # primal active-set steps of :func:`box_qp`: 6 muscles, a few bounds


def box_qp(H, g, steps=ACTIVE_SET_STEPS):
    r"""min 1/2 x^T H x + g^T x over the box [0, 1]^n (H positive definite), pure JAX: the
    unconstrained minimiser, then ``steps`` primal active-set steps — the variables at a
    bound whose gradient :math:`(Hx + g)_i` pushes outward stay fixed there, the others
    solve :math:`H_{FF} x_F = -(g_F + H_{FA} x_A)` — each clipped to the box. Exact once
    the active set is right (the KKT test of :func:`interior_qp` says whether it is);
    with no bound active it is the Cholesky solution itself."""
    x = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(H), -g)
    fixed_at = jnp.where(x < 0.0, 0.0, jnp.where(x > 1.0, 1.0, jnp.nan))

    def step(_, state):
        x, fixed_at = state
        fixed = jnp.isfinite(fixed_at)
        xa = jnp.where(fixed, fixed_at, 0.0)
        free = ~fixed
        M = H * (free[:, None] & free[None, :]) + jnp.diag(fixed.astype(H.dtype))
        x = jnp.clip(jnp.linalg.solve(M, jnp.where(free, -(g + H @ xa), xa)), 0.0, 1.0)
        grad = H @ x + g
        fixed_at = jnp.where((x <= 0.0) & (grad > 0.0), 0.0,
                             jnp.where((x >= 1.0) & (grad < 0.0), 1.0, jnp.nan))
        return x, fixed_at

    x, _ = jax.lax.fori_loop(0, steps, step, (jnp.clip(x, 0.0, 1.0), fixed_at))
    return x


def interior_qp(patient, alpha, tone, R=None):
    """Torque map, QP data and the box-QP minimiser (:func:`box_qp`) of one patient holding
    the rotation R (default primary gaze), with the box-QP KKT test of activation.py on it.
    The QP is the patient's activation objective, formed by
    :func:`pineye.solvers.activation.qp_matrices` from
    :func:`pineye.solvers.activation.gaze_qp`, as the proxsuite path forms it."""
    A, b, target = gaze_qp(jnp.eye(3) if R is None else R, patient, tone)
    H, g = qp_matrices(A, b, alpha, target)
    xc = box_qp(H, g)
    kkt = jnp.max(jnp.abs(xc - jnp.clip(xc - (H @ xc + g), 0.0, 1.0)))
    ok = jnp.all(jnp.isfinite(xc)) & (kkt <= KKT_TOLERANCE * jnp.maximum(1.0, jnp.max(jnp.abs(g))))
    return A, b, xc, ok


_batched_interior_qp = jax.jit(jax.vmap(interior_qp, in_axes=(0, None, None)))
_batched_gaze_qp = jax.jit(jax.vmap(gaze_qp, in_axes=(None, 0, None)))
batched_fit_force_ratio = jax.jit(jax.vmap(fit_force_ratio, in_axes=(0, 0, None, 0)))
#: the same with the ratio range as data (the paretic pathology's range differs)
batched_fit_force_ratio_in = jax.jit(jax.vmap(fit_force_ratio, in_axes=(0, 0, None, 0, None)))
batched_with_force_ratio = jax.jit(jax.vmap(with_force_ratio, in_axes=(0, None, 0)))
batched_recession = jax.jit(jax.vmap(_recession_with_chord, in_axes=(0, 0, 0, None)))
_batched_residual = jax.jit(jax.vmap(_residual_after, in_axes=(0, 0, None, 0)))


class ComitantFit(NamedTuple):
    offset_rad: jax.Array  # abduction offset of the command (exo +)
    activations: jax.Array  # (6,) the aligned eye's command (pineye.model.innervation)
    rotation: jax.Array  # primary-gaze equilibrium of the eye under that command
    deviation_rad: jax.Array  # its horizontal deviation (+ = abduction)
    iterations: jax.Array
    converged: jax.Array  # |D - target| <= COMITANT_TOLERANCE_RAD, stable gaze, QP solved
    qp_ok: jax.Array  # the command's QP solution passed the KKT test


def fit_comitant(patient, alpha, tone, target_rad) -> ComitantFit:
    r"""The comitant (innervational) pathology of one eye, pure JAX (vmap over drawn eyes):
    the command :math:`a(\delta)` holding the healthy twin at abduction :math:`\delta`
    (Listing rotation, the box-QP solution of the activation QP, :func:`interior_qp`)
    and the fixed-point iteration :math:`\delta \leftarrow \delta - (D(\delta) - D_{meas})`
    on the primary-gaze equilibrium :math:`D(\delta)` of the eye under it, from
    :math:`\delta = D_{meas}` (rad) — the iteration of
    :func:`pineye.surgery.planning.explain_deviation`, with its tolerance and iteration
    limit; each equilibrium warm-started from the previous one. A command whose QP solution
    fails the KKT test fails ``qp_ok`` (the draw is dropped, not solved another way)."""
    from .planning import COMITANT_MAX_ITERATIONS, COMITANT_TOLERANCE_RAD

    def evaluate(offset, R0):
        R_cmd = listing_rotation_array(offset, 0.0, patient.side)
        _, _, a, qp_ok = interior_qp(patient, alpha, tone, R_cmd)
        eq = equilibrium_without_tangent(a, patient, R0)
        error = patient.side * fick_from_rotation(eq.rotation)[0] - target_rad
        return a, eq, error, qp_ok & eq.converged & eq.stable

    def body(state):
        offset, _, R, k, error, _, _ = state
        offset = offset - error
        a, eq, error, ok = evaluate(offset, R)
        return offset, a, eq.rotation, k + 1, error, ok, ok

    def cond(state):
        _, _, _, k, error, ok, _ = state
        return (jnp.abs(error) > COMITANT_TOLERANCE_RAD) & (k < COMITANT_MAX_ITERATIONS) & ok

    a0, eq0, e0, ok0 = evaluate(target_rad, jnp.eye(3))
    offset, a, R, k, error, ok, _ = jax.lax.while_loop(
        cond, body, (jnp.asarray(target_rad, float), a0, eq0.rotation, 1, e0, ok0, ok0))
    _, _, _, qp_ok = interior_qp(patient, alpha, tone, listing_rotation_array(offset, 0.0,
                                                                          patient.side))
    converged = ok & (jnp.abs(error) <= COMITANT_TOLERANCE_RAD)
    # the command once aligned (what the recession fits hold): pineye.model.innervation
    aligned = composed_command(a, interior_qp(patient, alpha, tone, jnp.eye(3))[2])
    return ComitantFit(offset, aligned, R, error + target_rad, k, converged, qp_ok)


batched_fit_comitant = jax.jit(jax.vmap(fit_comitant, in_axes=(0, None, None, 0)))


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class BatchPlan:
    """Per-patient results of :func:`plan_batch` (numpy arrays, leading axis n, SI inside
    but mm/PD where the name says so). Entries whose ``converged`` is False are not plans:
    use them only to say which patient failed and at which step."""

    kind: str
    muscle: str
    deviation_pd: np.ndarray
    activations: np.ndarray  # (n, 6), order MUSCLES
    activation_ok: np.ndarray  # QP solved and passed its KKT test
    qp_iterations: np.ndarray
    force_ratio: np.ndarray
    pathology_converged: np.ndarray
    pathology_iterations: np.ndarray
    recession_mm: np.ndarray
    recession_chord_mm: np.ndarray
    recession_converged: np.ndarray  # converged and not pinned at the search bound
    recession_iterations: np.ndarray
    residual_pd: np.ndarray  # (n,) horizontal deviation left by the exact recession
    residual_ok: np.ndarray  # that equilibrium converged and is stable
    step_times_s: dict = field(default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def converged(self) -> np.ndarray:
        return (self.activation_ok & self.pathology_converged & self.recession_converged
                & self.residual_ok & np.isfinite(self.recession_mm)
                & np.isfinite(self.force_ratio))

    @property
    def size(self) -> int:
        return int(self.deviation_pd.shape[0])


def _check_deviations(deviations_pd, n: int) -> np.ndarray:
    dev = np.asarray(deviations_pd, dtype=float)
    if dev.shape != (n,):
        raise InputError(f"need one deviation per patient: {n} patients, deviations shaped "
                         f"{dev.shape}")
    if not np.all(np.isfinite(dev)) or np.any(dev <= 0) or np.any(dev > 100.0):
        bad = dev[~(np.isfinite(dev) & (dev > 0) & (dev <= 100.0))]
        raise InputError(f"deviations must be finite PD in (0, 100]; got {bad[:5]}")
    return dev


def ready(tree):
    return jax.block_until_ready(tree)


def plan_batch(patients: Patient, deviations_pd, kind: str = "exo", *,
               alpha: float = DEFAULT_ALPHA, tone: float | None = None,
               solver: str = "proxsuite", qp: str = "batched",
               progress: bool = False) -> BatchPlan:
    """Plan a one-muscle recession for every patient of a stacked batch (module docstring).

    patients: a stacked Patient (leading axis n); deviations_pd: (n,) measured deviations
    (PD > 0); kind: "exo" (LR) or "eso" (MR); alpha, tone, solver as in
    :func:`pineye.surgery.planning.plan`; qp: "batched" or "loop" (module docstring).
    ``step_times_s`` holds the wall time (s) of each step: activation_map (vmapped torque
    maps and, for qp="batched", the batched solve), activation_qp (the proxsuite calls: all
    of them for "loop", the fallbacks for "batched"), pathology, recession, simulation.
    """

    if kind not in OPERATED:
        raise InputError(f"kind must be 'exo' or 'eso', got {kind!r}")
    tone = default_tone() if tone is None else float(tone)
    n = batch_size(patients)
    dev = _check_deviations(deviations_pd, n)
    muscle = OPERATED[kind]
    mask = muscle_mask(muscle)
    times = {}
    t_start = time.perf_counter()

    acts, act_ok, qp_iters, qp_times = batch_activations(patients, alpha=alpha, tone=tone,
                                                         qp=qp, solver=solver,
                                                         progress=progress)
    times.update(qp_times)
    t2 = time.perf_counter()

    sign = 1.0 if kind == "exo" else -1.0
    targets = jnp.asarray(sign * np.arctan(dev / 100.0))
    acts_j = jnp.asarray(acts)
    fit = ready(batched_fit_force_ratio(patients, acts_j, mask, targets))
    t3 = time.perf_counter()
    times["pathology"] = t3 - t2

    sick = batched_with_force_ratio(patients, mask, fit.force_ratio)
    rec, chord = ready(batched_recession(patients, sick, acts_j, mask))
    t4 = time.perf_counter()
    times["recession"] = t4 - t3

    angles, residual_ok = ready(_batched_residual(sick, acts_j, mask, rec.recession_m))
    t5 = time.perf_counter()
    times["simulation"] = t5 - t4

    with np.errstate(invalid="ignore"):
        residual_pd = pd_from_rad(np.asarray(angles)[:, 0])
    return BatchPlan(
        kind=kind,
        muscle=muscle,
        deviation_pd=dev,
        activations=acts,
        activation_ok=act_ok,
        qp_iterations=qp_iters,
        force_ratio=np.asarray(fit.force_ratio),
        pathology_converged=np.asarray(fit.converged),
        pathology_iterations=np.asarray(fit.iterations),
        recession_mm=np.asarray(rec.recession_m) / MM,
        recession_chord_mm=np.asarray(chord) / MM,
        recession_converged=np.asarray(rec.converged) & ~np.asarray(rec.at_bound),
        recession_iterations=np.asarray(rec.iterations),
        residual_pd=residual_pd,
        residual_ok=np.asarray(residual_ok),
        step_times_s=times,
        wall_time_s=t5 - t_start,
    )


def batch_activations(patients: Patient, *, alpha: float = DEFAULT_ALPHA, tone: float,
                      qp: str = "batched", solver: str = "proxsuite", progress: bool = False):
    """Healthy activations of every patient of a batch: (activations (n, 6), ok (n,),
    proxsuite iterations (n,; 0 where the batched solve answered), step times (s)).
    A patient whose QP fails keeps the placeholder activations ``tone`` with ok False."""
    from tqdm.auto import tqdm

    if qp not in ("batched", "loop"):
        raise InputError(f"qp must be 'batched' or 'loop', got {qp!r}")
    if not math.isfinite(alpha) or alpha < 0:
        raise InputError(f"alpha must be a finite non-negative number, got {alpha}")
    if not math.isfinite(tone) or not 0.0 <= tone <= 1.0:
        raise InputError(f"tone must be an activation in [0, 1], got {tone}")
    n = batch_size(patients)
    t0 = time.perf_counter()
    if qp == "batched" and solver == "proxsuite":
        A, b, x, ok = jax.device_get(_batched_interior_qp(patients, float(alpha), float(tone)))
        acts, act_ok = np.array(x), np.array(ok)
        targets = None  # formed below only if some patient falls back to the QP solver
    else:  # every QP through solve_activation_qp (another back-end is never bypassed)
        A, b, targets = jax.device_get(_batched_gaze_qp(jnp.eye(3), patients, float(tone)))
        acts, act_ok = np.full((n, len(MUSCLES)), float(tone)), np.zeros(n, dtype=bool)
    t1 = time.perf_counter()
    iters = np.zeros(n, dtype=int)
    todo = np.flatnonzero(~act_ok)
    if len(todo) and targets is None:
        # the tone targets of the patients' objectives, for the patients solved one by one
        targets = np.asarray(_batched_gaze_qp(jnp.eye(3), patients, float(tone))[2])
    for i in tqdm(todo, desc="activation QPs", disable=not progress, leave=False):
        try:
            res = solve_activation_qp(A[i], b[i], alpha=alpha, tone=tone, solver=solver,
                                      target=targets[i])
        except PineyeError:
            acts[i] = tone  # finite placeholder; the patient is reported as failed
            continue
        acts[i], act_ok[i], iters[i] = res.activations, True, int(res.iterations or 0)
    t2 = time.perf_counter()
    return acts, act_ok, iters, {"activation_map": t1 - t0, "activation_qp": t2 - t1}


def plan_cohort(cohort: VirtualCohort, **kw) -> BatchPlan:
    """:func:`plan_batch` on a :class:`VirtualCohort`."""
    return plan_batch(cohort.patients, cohort.deviations_pd, cohort.kind, **kw)

