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

from ..parallel import vmap_over_devices
from ..records import Record
from ..solvers.activation import (DEFAULT_ALPHA, gaze_qp, qp_matrices,
                                  solve_activation_qp)
from ..solvers.equilibrium import equilibrium
from .pathology import ComitantFit, fit_comitant, fit_force_ratio, with_force_ratio  # noqa: F401
from ..solvers.boxqp import ACTIVE_SET_STEPS, box_qp, gaze_activations  # noqa: F401
from ..model.patient import MUSCLES, Patient
from ..model.rotations import fick_from_rotation
from .recession import fit_recession, recessed, recession_chord
from .results import StepInfo
from ..model.perturbations import ANTAGONIST, OPERATED, PARAMETER_NAMES as PERTURBED_PARAMETERS, \
    default_sd, perturbed_patient
from ..model.physical import physical_problems
from ..units import MM, pd_from_rad
from .calibrations import default_tone
from ..errors import PineyeError, InputError, Status

CLIP_SD = 3.0  # perturbations beyond 3 SD are not a plausible patient of the cohort




# ----------------------------------------------------------------------------- pytrees


def stack_patients(patients) -> Patient:
    """One stacked Patient (leading axis n) from a sequence of n patients."""
    patients = list(patients)
    if not patients:
        raise InputError("no patients to stack")
    # stacked on the host (numpy): no compiled stack per leaf shape
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *patients)


def batch_size(patients: Patient) -> int:
    return int(patients.f_max.shape[0])


def patient_at(patients: Patient, i: int) -> Patient:
    """Patient i of a stacked batch (an ordinary, unbatched Patient)."""
    return jax.tree.map(lambda x: x[i], patients)


#: the perturbed batch made split over the CPU devices, as the batched programs that read it
#: take it (made on one device, each of those calls would first re-split every leaf)
_perturbed_batch = jax.jit(vmap_over_devices(perturbed_patient, (None, 0, None, None)))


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
    patients = _perturbed_batch(base, deltas, muscle_mask(operated),
                                muscle_mask(ANTAGONIST[operated]))
    return VirtualCohort(patients, deviations, kind, deltas, int(seed),
                         physical_patients(patients))


def physical_patients(patients: Patient) -> np.ndarray:
    """(n,) bool: the checks every patient passes (:mod:`pineye.model.physical`: the loader's,
    over the +-30 deg field), vectorised over a stacked batch."""
    return np.array([p is None for p in physical_problems(patients)])


def muscle_mask(muscle: str):
    """The one-hot (6,) selector of ``muscle`` (numpy: a constant, no device program)."""
    return np.eye(len(MUSCLES))[MUSCLES.index(muscle)]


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


def interior_qp(patient, alpha, tone, R=None):
    """Torque map, QP data and the box-QP minimiser (:func:`pineye.solvers.boxqp.box_qp`)
    of one patient holding the rotation R (default primary gaze), with the box-QP KKT test
    of activation.py on it: (A, b, activations, ok)."""
    A, b, x, ok, _ = gaze_activations(patient, alpha, tone, R)
    return A, b, x, ok


_batched_interior_qp = jax.jit(vmap_over_devices(interior_qp, (0, None, None)))
_batched_gaze_qp = jax.jit(vmap_over_devices(gaze_qp, (None, 0, None)))
batched_fit_force_ratio = jax.jit(vmap_over_devices(fit_force_ratio, (0, 0, None, 0)))
#: the same with the ratio range as data (the paretic pathology's range differs)
batched_fit_force_ratio_in = jax.jit(vmap_over_devices(fit_force_ratio, (0, 0, None, 0, None)))
batched_with_force_ratio = jax.jit(vmap_over_devices(with_force_ratio, (0, None, 0)))
batched_recession = jax.jit(vmap_over_devices(_recession_with_chord, (0, 0, 0, None)))
_batched_residual = jax.jit(vmap_over_devices(_residual_after, (0, 0, None, 0)))


batched_fit_comitant = jax.jit(vmap_over_devices(fit_comitant, (0, None, None, 0)))


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class BatchPlan(Record):
    """Per-patient results of :func:`plan_batch` (numpy arrays, leading axis n, SI inside
    but mm/PD where the name says so). Entries whose ``converged`` is False are not plans:
    use them only to say which patient failed and at which step. ``to_dict``/``to_json``:
    :mod:`pineye.records` (arrays as lists, a non-finite entry as null).

    Attributes: ``kind``, ``muscle``; ``deviation_pd`` (n,) PD; ``activations`` (n, 6)
    healthy primary-gaze activations (order MUSCLES); ``activation_ok``: that QP solved and
    passed its KKT test; ``qp_iterations``; ``force_ratio`` (n,) the fitted F_max multiple
    (1.0 comitant); ``pathology_converged``, ``pathology_iterations``; ``recession_mm``
    (n,) r* (mm of sclera); ``recession_chord_mm`` (n,) the insertion's straight
    displacement (mm); ``recession_converged`` (converged and not pinned at the search
    bound), ``recession_iterations``; ``residual_pd`` (n,) the horizontal deviation the
    exact recession leaves (PD); ``residual_ok``: that equilibrium converged and is stable;
    ``steps``: step name -> :class:`~pineye.surgery.results.StepInfo` (its wall time, s;
    the per-patient iterations are the fields above) and ``wall_time_s`` (s).
    """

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
    steps: dict[str, StepInfo] = field(default_factory=dict)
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
    ``steps`` holds the wall time (s) of each step: with qp="batched" and proxsuite
    as the reference solver, one step, "program" (the compiled plan program under vmap);
    otherwise activation_map (vmapped torque maps), activation_qp (the proxsuite calls),
    pathology, recession, simulation.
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

    if qp == "batched" and solver == "proxsuite":
        planned = _plan_batch_program(patients, dev, kind, muscle, float(alpha), tone, t_start)
        if planned is not None:
            return planned

    acts, act_ok, qp_iters, qp_times = batch_activations(patients, alpha=alpha, tone=tone,
                                                         qp=qp, solver=solver,
                                                         progress=progress)
    times.update(qp_times)
    t2 = time.perf_counter()

    sign = 1.0 if kind == "exo" else -1.0
    targets = sign * np.arctan(np.asarray(dev, dtype=float) / 100.0)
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
        steps=StepInfo.timed(times),
        wall_time_s=t5 - t_start,
    )


def _plan_batch_program(patients, dev, kind, muscle, alpha, tone, t_start):
    """:func:`plan_batch` by the compiled planner under vmap
    (:data:`pineye.surgery.planner.batched_plan_recession`: one program for the batch, the
    overacting pathology, with the one what-if the batch reads, the equilibrium after r*),
    or None when a healthy QP fails its KKT test in JAX (the caller then runs the
    step-by-step pipeline, whose proxsuite fallback solves it)."""
    from .pathology import FORCE_RATIO_RANGE
    from .planner import batched_plan_recession

    mask = np.asarray(muscle_mask(muscle))
    sign = 1.0 if kind == "exo" else -1.0
    targets = sign * np.arctan(np.asarray(dev, dtype=float) / 100.0)
    out = jax.device_get(batched_plan_recession(
        patients, targets, mask, mask, np.asarray(FORCE_RATIO_RANGE), alpha, float(tone),
        comitant=False, check=True))
    if not np.all(out.healthy_qp_ok):
        return None
    t1 = time.perf_counter()
    angles = np.asarray(out.check_angles_rad)
    eq_ok = (np.asarray(out.check.converged) & np.asarray(out.check.stable)
             & np.all(np.isfinite(angles), axis=1))
    with np.errstate(invalid="ignore"):
        residual_pd = pd_from_rad(angles[:, 0])
    return BatchPlan(
        kind=kind, muscle=muscle, deviation_pd=dev,
        activations=np.asarray(out.healthy_activations),
        activation_ok=np.asarray(out.healthy_qp_ok),
        qp_iterations=np.zeros(len(dev), dtype=int),
        force_ratio=np.asarray(out.pathology.value),
        pathology_converged=np.asarray(out.pathology.status) == Status.CONVERGED,
        pathology_iterations=np.asarray(out.pathology.iterations),
        recession_mm=np.asarray(out.recession.value) / MM,
        recession_chord_mm=np.asarray(out.recession_chord_m) / MM,
        recession_converged=np.asarray(out.recession.status) == Status.CONVERGED,
        recession_iterations=np.asarray(out.recession.iterations),
        residual_pd=residual_pd, residual_ok=eq_ok,
        steps=StepInfo.timed({"program": t1 - t_start}), wall_time_s=t1 - t_start)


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
        A, b, targets = jax.device_get(_batched_gaze_qp(np.eye(3), patients, float(tone)))
        acts, act_ok = np.full((n, len(MUSCLES)), float(tone)), np.zeros(n, dtype=bool)
    t1 = time.perf_counter()
    iters = np.zeros(n, dtype=int)
    todo = np.flatnonzero(~act_ok)
    if len(todo) and targets is None:
        # the tone targets of the patients' objectives, for the patients solved one by one
        targets = np.asarray(_batched_gaze_qp(np.eye(3), patients, float(tone))[2])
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

