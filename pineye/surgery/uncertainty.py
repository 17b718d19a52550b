r"""Dose under uncertainty: each 0.5 mm option's chance of success over the anatomical spread.

**The question.** The surgeon measures a deviation D and plans on a model eye; the patient's
eye is one of many that differ from it within the anatomical spread. For each candidate dose
d on the 0.5 mm grid, what post-operative primary deviation should be expected, and how likely
is it to land within a success threshold?

**The distribution (stated).** The six parameters of the sensitivity study
(``data/sensitivity_parameters.csv``: eye size, the operated muscle's insertion and pulley,
its tendon slack, the passive force scale, the antagonist's maximal force) are drawn
*jointly* as independent normal deviates with the SDs of that file, each clipped at
+-3 SD (:func:`pineye.surgery.batch.virtual_patients`, the cohort generator, with NumPy's
``default_rng(seed)``; default 1,000 draws, seed 0). Draws that fail the loader's physical
checks are dropped and counted.

**The physics.** The deviation is measured, not sampled: every drawn eye gets its own
pathology refitted so that it shows the measured D, of the plan's kind
(:mod:`pineye.surgery.pathology`): *comitant* (the default; innervational: the command is
the drawn eye's own healthy command for abduction delta, the solution of its activation
QP (batch.box_qp), and delta is iterated until its primary-gaze equilibrium shows D:
:func:`pineye.surgery.batch.fit_comitant`), *overacting* or *paretic* (the drawn eye's
healthy activations, the batched activation QP, and the operated muscle's, or its
antagonist's, F_max ratio refitted by vmapped Newton); then every candidate dose is
simulated on it (the equilibrium after the operation, vmapped over the draws, the doses in
sequence, each warm-started at the previous dose's gaze). A draw whose pathology fit fails
(no force in range explains D, a command with a muscle at an activation bound, or no stable
equilibrium) is dropped and counted; a draw whose post-operative equilibrium fails at a dose
counts as not successful at that dose. The *nominal* column is the plan's eye (the plan's
own functions): for the unilateral recession it is ``simulate`` of that dose.

**Procedures.** ``unilateral``: the options are recessions of the operated muscle.
``bilateral``: both eyes recessed by the option, each eye carrying half the deviation
angle (the plan's default share) and refitted to it; the fellow eye is the drawn eye's
mirror image (the plan's own assumption for the fellow), so the relative deviation is twice
the drawn eye's angle. ``recess-resect``: the antagonist's resection is the nominal plan's
(its split criterion), the options are the recession beside it.

**What is reported per dose.** The distribution of the post-operative horizontal deviation
(mean, SD, 5/50/95 % quantiles; PD, + = exo), P(|dev| <= 5 PD), P(|dev| <= 10 PD) (the motor
criterion of adult outcome studies; Hatt SR et al. 2012, *within 10 PD*), and the risks of
over-correction beyond 10 PD (a consecutive deviation of the other kind) and of
under-correction beyond 10 PD. The **best option** maximises P(|dev| <= 10 PD); ties (equal
counts) go to the larger P(|dev| <= 5 PD), then to the option nearest the nominal one. The
**nominal option** is the plan's: r* of the nominal eye on the 0.5 mm grid.

**Candidates.** The grid values within ``window_mm`` (default 2.5 mm, 11 options) of the
nominal option, from 0.5 mm up to the cap; ``window_mm=None`` takes every grid value from
0.5 mm to the cap. Only those doses are simulated, padded by repeating the last one to a
whole number of blocks of the most the default window holds (:func:`simulated_doses`,
:func:`dose_block`: one compiled shape for every window, a block a call); each draw's exact r* starts from where its simulated deviation
crosses zero, or from the secant through them where it does not cross within the window.

**Gradients.** Beside the sampled spread of r* (each draw's own exact r*, from the batched
recession fit), the first-order spread from the implicit derivatives
:math:`\partial r^*/\partial\theta_j` at the nominal eye, for the plan's pathology, all
six at once (:func:`recession_gradient`): :math:`\sigma_{lin} =
\sqrt{\sum_j (\partial r^*/\partial \theta_j\, \sigma_j)^2}`. The chain is: the command
(the box-QP solution of the activation QP — at primary gaze, or, comitant, at abduction
delta — a Cholesky solve on the free muscles, differentiable in closed form), the
pathology :math:`D(x, \theta) = D_{meas}` (x the force ratio or the offset delta) and the
recession's :math:`D_{post}(r, x, \theta) = 0` (the post-operative horizontal deviation at
primary gaze, which the recession fit zeroes), both differentiated by the implicit function
theorem in forward mode from the converged nominal solution
(:func:`_implicit_recession_gradient`), so no loop is differentiated.

This module computes; :mod:`pineye.clinical.uncertainty` presents (the table as text, the
probability figure), and ``pineye bench`` times it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError, NoSolutionError, Status
from ..options import ModelOptions, model_options
from ..parallel import vmap_over_devices
from ..records import Record
from ..model.rotations import fick_from_rotation
from ..solvers.activation import DEFAULT_ALPHA
from ..solvers.equilibrium import equilibrium, equilibrium_without_tangent
from ..solvers.versions import clinical_fick, listing_rotation_array, own_position_gaze
from ..units import MM, pd_from_rad, rad_from_pd
from . import batch
from .operations import GRID_MM, MAX_RESECTION_MM, on_grid, recession_cap_mm
from .cases import patient_label
from .kernels import jit_fit_recession, jit_resected, jit_with_force_ratio, resected
from .procedures import PROCEDURES
from .pathology import (DEFAULT_PATHOLOGY, aligned_command, check_pathology,
                        horizontal_deviation, pathological_muscle, ratio_range_for,
                        with_force_ratio)
from ..model.insertions import recession_path, with_insertion
from .recession import RECESSION_SEARCH_RANGE_M, fit_recession, read_recession_fit, recessed
from .results import StepInfo

from ..choices import DEFAULT_DRAWS, DEFAULT_SEED, DEFAULT_WINDOW_MM  # noqa: E402
SUCCESS_PD = 10.0  # motor success: within 10 PD (Hatt 2012)
TIGHT_PD = 5.0
RECESSION_LIMIT_MM = RECESSION_SEARCH_RANGE_M[1] / MM
OVERCORRECTION_PD = 10.0
DISTRIBUTION = ("independent normal per parameter (SDs of data/sensitivity_parameters.csv), "
                f"clipped at +-{batch.CLIP_SD:g} SD, numpy default_rng(seed); deviation fixed "
                "at the measured value; each draw's pathology refitted to it")


# ----------------------------------------------------------------------------- compiled core


# Post-operative equilibria stop at this residual torque (N·m): at the plant's ~1e-2 N·m/rad
# stiffness the gaze is then within ~1e-8 rad (6e-7 PD) of the exact one, far below the
# 0.01 PD the tables print; the default 1e-13 N·m costs one more Newton iteration per dose.
POSTOP_TORQUE_TOLERANCE_NM = 1e-10


def _postop_one(sick, activations, mask, insertion, ant_mask, resection_m, R0):
    """Horizontal deviation (rad, + = abduction), ok flag and equilibrium after one dose on
    one eye: the masked muscle inserting at ``insertion`` (its recessed place), the
    antagonist resected by ``resection_m`` (0 for a recession alone), the Newton solve
    warm-started at R0."""
    eye = with_insertion(resected(sick, ant_mask, resection_m), mask, insertion)
    eq = equilibrium_without_tangent(activations, eye, R0, POSTOP_TORQUE_TOLERANCE_NM)
    h = sick.side * fick_from_rotation(eq.rotation)[0]
    return h, eq.converged & eq.stable & jnp.isfinite(h), eq.rotation


def _postop_doses(sick, activations, mask, doses_m, ant_mask, resection_m):
    """(k,) deviations and ok flags of one eye: the doses (ascending; their insertions along
    one path, insertions.recession_path) one after another (lax.scan), each warm-started at
    the previous dose's equilibrium (0.5 mm apart: about half the Newton iterations of a
    start at primary gaze)."""
    paths = recession_path(sick, mask, doses_m)  # (k, 3)

    def step(R, insertion):
        h, ok, R_new = _postop_one(sick, activations, mask, insertion, ant_mask, resection_m, R)
        return jnp.where(ok, R_new, R), (h, ok)

    _, (h, ok) = jax.lax.scan(step, jnp.eye(3), paths)
    return h, ok


#: (n, k) deviations and ok flags of n stacked eyes (:func:`_postop_doses` of each), the
#: eyes split over the CPU devices (pineye.parallel)
_batched_postop = vmap_over_devices(_postop_doses, (0, 0, None, None, None, None))


@jax.jit
def _postop_with_nominal(nominal, drawn, nominal_activations, activations, mask, doses_m,
                         ant_mask, resection_m):
    """:func:`_batched_postop` of the nominal eye (one Patient) and the drawn eyes (stacked)
    in one call, the nominal eye as lane 0: ((k,) deviations, (k,) ok flags) of the nominal
    eye and ((n, k), (n, k)) of the draws."""
    eyes = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), nominal, drawn)
    acts = jnp.concatenate([nominal_activations[None], activations])
    h, ok = _batched_postop(eyes, acts, mask, doses_m, ant_mask, resection_m)
    return h[0], ok[0], h[1:], ok[1:]


@jax.jit
def _zero_crossing_m(h, ok, doses_m):
    """Per draw, the dose (m) where the simulated deviation h (n, k) crosses zero, linearly
    interpolated between the simulated doses (ascending, a dose may repeat) that bracket it;
    where it does not cross within them, the secant through the first and last dose,
    extended (the deviation is near-linear in the dose over a few mm) and kept in
    RECESSION_SEARCH_RANGE_M; the nearer end where either end has no equilibrium. A start
    for the exact recession fit, not a result."""
    h = jnp.where(ok, h, jnp.nan)
    cross = (h[:, :-1] * h[:, 1:] <= 0.0) & jnp.isfinite(h[:, :-1]) & jnp.isfinite(h[:, 1:])
    j = jnp.argmax(cross, axis=1)
    rows = jnp.arange(h.shape[0])
    h0, h1 = h[rows, j], h[rows, j + 1]
    t = jnp.clip(h0 / jnp.where(h0 == h1, 1.0, h0 - h1), 0.0, 1.0)
    inside = doses_m[j] + t * (doses_m[j + 1] - doses_m[j])
    first, last = h[:, 0], h[:, -1]
    secant_ok = jnp.isfinite(first) & jnp.isfinite(last) & (first != last)
    secant = doses_m[-1] - last * (doses_m[-1] - doses_m[0]) / jnp.where(secant_ok,
                                                                        last - first, 1.0)
    secant = jnp.clip(secant, RECESSION_SEARCH_RANGE_M[0], RECESSION_SEARCH_RANGE_M[1])
    # without the secant: still deviating the same way at the top (start there) or already
    # over the other way at the smallest dose (start at zero)
    same_way = jnp.nan_to_num(last * first, nan=1.0) > 0.0
    nearer = jnp.where(jnp.abs(jnp.nan_to_num(last, nan=1.0))
                       < jnp.abs(jnp.nan_to_num(first, nan=1.0)), doses_m[-1], 0.0)
    outside = jnp.where(secant_ok, secant, jnp.where(same_way, nearer, 0.0))
    return jnp.where(jnp.any(cross, axis=1), inside, outside)


# |D(r*)| of each draw's r*: 1e-9 rad puts r* within ~2e-8 mm (dD/dr ~ 0.06 rad/mm), far
# below the spread it feeds; the plan's 1e-11 rad sits at the equilibrium's noise floor,
# where a few draws take the iteration limit and, under vmap, hold every draw back.
DRAW_RECESSION_TOLERANCE_RAD = 1e-9


@jax.jit
def _batched_recession_from(sick, activations, mask, ant_mask, resection_m, start_m):
    """Each draw's exact r* (surgery.recession.fit_recession) after the antagonist's resection
    by ``resection_m`` (m; 0 for none), started at ``start_m``."""
    def one(p, a, s):
        return fit_recession(resected(p, ant_mask, resection_m), a, mask, start_m=s,
                             tolerance_rad=DRAW_RECESSION_TOLERANCE_RAD)

    return vmap_over_devices(one, (0, 0, 0))(sick, activations, start_m)


def _commands(x, patient, alpha, tone, carrier_mask, comitant: bool):
    """(unoperated command, aligned command, eye) of one pathology with parameter x:
    comitant, the twin's command holding abduction x (rad), its horizontal recti's share with
    the cyclovertical muscles' of primary gaze (the aligned eye's command,
    pineye.model.innervation) and the eye as it is; else the healthy primary-gaze command
    (both) and the eye with the carrier's F_max x x."""
    if comitant:
        R = listing_rotation_array(x, 0.0, patient.side)
        a = batch.interior_qp(patient, alpha, tone, R)[2]
        return a, aligned_command(a, batch.interior_qp(patient, alpha, tone)[2]), patient
    a = batch.interior_qp(patient, alpha, tone)[2]
    return a, a, with_force_ratio(patient, carrier_mask, x)


def _implicit_recession_gradient(base, op_mask, ant_mask, carrier_mask, alpha, tone, x0, r0,
                                 resection_m, *, comitant):
    r"""dr*/dtheta (m per unit of each perturbed parameter, (6,)) at the nominal eye, by the
    implicit function theorem on the two equations a plan solves, from the converged nominal
    solution (x0 = the pathology's parameter, r0 = r*):

    .. math::
        D(x, \theta) = D_{meas}, \qquad D_{post}(r, x, \theta) = 0
        \;\Rightarrow\;
        \frac{dx}{d\theta} = -\frac{\partial_\theta D}{\partial_x D}, \qquad
        \frac{dr^*}{d\theta} = -\frac{\partial_\theta D_{post}
            + \partial_x D_{post}\, dx/d\theta}{\partial_r D_{post}}

    (D the unoperated eye's horizontal deviation under the pathology's command, D_post the
    operated eye's, both in rad, at theta = 0). Forward mode: one primal evaluation of
    (D, D_post) and their derivatives along the 8 unit tangents of z = (theta, x, r) at once
    (``jax.jacfwd``; D does not depend on r), through the equilibria's implicit tangents. The
    two share the perturbed eye and its commands, and their two equilibria are one vmapped
    solve: a third of the program that differentiated D and D_post apart (12,400 against
    20,000 lines of StableHLO for 25 PD of comitant exotropia; XLA compilation 11.7 against
    18.5 s and 46 against 92 MB, the same process, same minutes), the same gradient to 1e-12
    relative. That in turn replaced a reverse pass over r*(theta) linearised about the
    nominal solution (3.0 MB of StableHLO against 2.0 MB for the forward pair)."""
    def deviations(z):
        p, x = batch.perturbed_patient(base, z[:6], op_mask, ant_mask), z[6]
        unoperated, aligned, eye = _commands(x, p, alpha, tone, carrier_mask, comitant)
        operated = recessed(resected(eye, ant_mask, resection_m), op_mask, z[7])
        eyes = jax.tree.map(lambda u, v: jnp.stack([u, v]), eye, operated)
        rotations = jax.vmap(lambda a, e: equilibrium(a, e).rotation)(
            jnp.stack([unoperated, aligned]), eyes)
        return jax.vmap(horizontal_deviation, in_axes=(0, None))(rotations, p)

    jd, jp = jax.jacfwd(deviations)(jnp.concatenate([jnp.zeros(6), x0[None], r0[None]]))
    dx = -jd[:6] / jd[6]
    return -(jp[:6] + jp[6] * dx) / jp[7]


_recession_gradient = jax.jit(_implicit_recession_gradient, static_argnames=("comitant",))


def _gaze_one(healthy, eye, alpha, tone, command_h, target_h, v):
    """One gaze of one drawn eye: the twin's command for (command_h, v) (rad, this eye's
    abduction and elevation) and the deviation (rad, clinical signs) from the target
    (target_h, v) of the eye's equilibrium under it, warm-started at the command's gaze."""
    s = healthy.side
    Rc = listing_rotation_array(command_h, v, s)
    _, _, a, qp_ok = batch.interior_qp(healthy, alpha, tone, Rc)
    eq = equilibrium_without_tangent(a, eye, Rc)
    d = clinical_fick(eq.rotation, s) - clinical_fick(listing_rotation_array(target_h, v, s), s)
    return d, qp_ok & eq.converged & eq.stable & jnp.all(jnp.isfinite(d))


def _gaze_one_own_position(healthy, eye, alpha, tone, command_h, target_h, v):
    """:func:`_gaze_one` for a comitant eye: the horizontal recti's command of the gaze +
    offset, the cyclovertical muscles' of the eye's own position, solved to its fixed point
    by :func:`pineye.solvers.versions.own_position_gaze` (the table's rule and solve); a
    draw's gaze counts where that solve is CONVERGED."""
    s = healthy.side
    Rc = listing_rotation_array(command_h, v, s)
    _, _, a, qp_ok = batch.interior_qp(healthy, alpha, tone, Rc)
    own = own_position_gaze(healthy, eye, alpha, tone, a, Rc, v)
    d = own.fick_rad - clinical_fick(listing_rotation_array(target_h, v, s), s)
    return d, qp_ok & own.ok & jnp.all(jnp.isfinite(d))


_gazes_one_eye = jax.vmap(_gaze_one, in_axes=(None, None, None, None, 0, 0, 0))
_batched_gazes = jax.jit(vmap_over_devices(_gazes_one_eye, (0, 0, None, None, 0, None, None)))
_batched_gazes_own_position = jax.jit(vmap_over_devices(
    jax.vmap(_gaze_one_own_position, in_axes=(None, None, None, None, 0, 0, 0)),
    (0, 0, None, None, 0, None, None)))


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class DoseOutcome(Record):
    """One candidate dose: the post-operative primary deviation over the draws (PD, + = exo)."""

    recession_mm: float
    nominal_residual_pd: float  # on the nominal eye
    mean_pd: float
    sd_pd: float
    q05_pd: float
    q50_pd: float
    q95_pd: float
    p_within_5: float
    p_within_10: float
    p_over_10: float  # over-correction: beyond 10 PD of the other kind
    p_under_10: float  # under-correction: beyond 10 PD of the same kind
    n_no_equilibrium: int  # draws without a stable post-operative gaze (counted as failures)


@dataclass(frozen=True)
class GradientTerm(Record):
    parameter: str
    sd: float  # SI (fraction or m)
    derivative_mm: float  # dr*/dtheta * 1 SD (mm per SD)


@dataclass(frozen=True)
class DoseUncertainty(Record):
    """How certain a plan's dose is (:func:`dose_uncertainty`): the nominal eye's plan and
    the outcome of each candidate dose over eyes drawn from the parameters' distributions,
    each refitted to the measured deviation. ``to_dict``/``to_json``: :mod:`pineye.records`
    (a statistic over no valid draw is NaN in memory and null in JSON).

    Attributes: ``patient``, ``kind``, ``muscle``, ``deviation_pd`` (PD), ``cap_mm`` (mm);
    ``distribution``: how the parameters are drawn; ``draws``, ``seed``, ``n_valid`` (draws
    with a plan) and ``dropped`` (reason -> count); ``nominal_recession_mm``: r* of the
    nominal eye (mm, exact); ``nominal_option_mm``: on the 0.5 mm grid; ``best_option_mm``
    and ``best_differs``: the candidate dose with the most draws within 10 PD (then 5 PD),
    and whether it differs from the nominal option; ``options``: one :class:`DoseOutcome` per candidate
    dose (PD over the draws); ``recession_mean_sampled_mm``, ``recession_sd_sampled_mm``:
    r* over the draws (mm); ``recession_sd_gradient_mm``: its first-order SD from the
    gradient (mm); ``gradient``: the :class:`GradientTerm` of each parameter;
    ``wall_time_s`` (s) and ``steps`` (step name -> :class:`~pineye.surgery.results.StepInfo`,
    its wall time, s); ``procedure``, ``pathology``,
    ``pathology_detail``, ``resection_mm`` (mm; recess-resect's split): what the options
    are.
    """

    patient: str
    kind: str
    muscle: str
    deviation_pd: float
    cap_mm: float
    distribution: str
    draws: int
    seed: int
    n_valid: int
    dropped: dict  # reason -> count
    nominal_recession_mm: float  # r* of the nominal eye (exact)
    nominal_option_mm: float  # on the grid
    best_option_mm: float
    best_differs: bool
    options: list
    recession_mean_sampled_mm: float
    recession_sd_sampled_mm: float
    recession_sd_gradient_mm: float
    gradient: list
    wall_time_s: float = 0.0
    steps: dict[str, StepInfo] = field(default_factory=dict)
    # what the options are: "unilateral" (recess ``muscle``), "bilateral" (recess ``muscle``
    # in both eyes by the option, each eye carrying half the deviation angle) or
    # "recess-resect" (recess ``muscle`` by the option, resect its antagonist by
    # ``resection_mm``, the nominal plan's split); the pathology refitted in every draw
    procedure: str = "unilateral"
    pathology: str = DEFAULT_PATHOLOGY
    pathology_detail: str = ""
    resection_mm: float = 0.0

    def option(self, recession_mm: float) -> DoseOutcome:
        for o in self.options:
            if abs(o.recession_mm - recession_mm) < 1e-9:
                return o
        raise InputError(f"{recession_mm:g} mm is not one of the candidate doses "
                         f"({', '.join(f'{o.recession_mm:g}' for o in self.options)})")


# ----------------------------------------------------------------------------- public API


def candidate_doses(nominal_mm: float, cap_mm: float, window_mm=DEFAULT_WINDOW_MM) -> np.ndarray:
    """Grid doses (mm): within ``window_mm`` of ``nominal_mm`` (or all, window None), in
    [0.5 mm, cap]."""
    top = math.floor(cap_mm / GRID_MM + 1e-9) * GRID_MM
    if window_mm is None:
        lo, hi = GRID_MM, top
    else:
        from ..checks import number

        w = number(window_mm, "the dose window (mm)", 0.0, None, unit="mm")
        lo, hi = max(GRID_MM, nominal_mm - w), min(top, nominal_mm + w)
    k0, k1 = math.ceil(lo / GRID_MM - 1e-9), math.floor(hi / GRID_MM + 1e-9)
    return np.arange(k0, k1 + 1) * GRID_MM


def simulated_doses(shown_mm: np.ndarray, cap_mm: float,
                    window_mm=DEFAULT_WINDOW_MM) -> np.ndarray:
    """The doses (mm, ascending) simulated on every drawn eye for the options ``shown_mm``
    (:func:`candidate_doses`): those, the last repeated up to the most the default window
    holds on the grid (never more than the grid holds up to the cap), or, for a larger
    window or every grid dose, up to a whole number of such blocks: the drawn eyes are
    simulated a block at a time (:func:`dose_block`), so one array shape, one compiled
    program, serves every window."""
    every = candidate_doses(GRID_MM, cap_mm, None).size
    block = dose_block(cap_mm)
    size = max(shown_mm.size, block) if window_mm is not None else max(every, block)
    size = -(-size // block) * block
    return np.concatenate([shown_mm, np.full(size - shown_mm.size, shown_mm[-1])])


def dose_block(cap_mm: float) -> int:
    """Doses simulated per call (:func:`simulated_doses`): the grid doses the default window
    holds around a grid dose, or every grid dose up to the cap where those are fewer."""
    held = math.floor(2.0 * float(DEFAULT_WINDOW_MM) / GRID_MM + 1e-9) + 1
    return min(candidate_doses(GRID_MM, cap_mm, None).size, held)


def check_draws(draws, seed) -> tuple[int, int]:
    try:
        n, s = int(draws), int(seed)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"draws and seed must be integers, got {draws!r}, {seed!r}") from None
    if n != draws or not 1 <= n <= 100_000:
        raise InputError(f"draws must be an integer between 1 and 100000, got {draws!r}")
    if s != seed or s < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    return n, s


@dataclass(frozen=True)
class _Setting:
    """One uncertainty question, checked: what is operated and how the deviation is explained."""

    pm: object  # PatientModel
    kind: str
    muscle: str
    antagonist: str
    deviation_pd: float
    target_pd: float  # what one eye's pathology explains (half the angle for bilateral)
    pathology: str
    procedure: str
    alpha: float
    tone: float
    cap_mm: float

    @property
    def sign(self) -> float:
        return 1.0 if self.kind == "exo" else -1.0

    @property
    def target_rad(self) -> float:
        return self.sign * rad_from_pd(self.target_pd)

    @property
    def eyes(self) -> int:  # eyes operated alike (bilateral: the fellow is the mirror image)
        return 2 if self.procedure == "bilateral" else 1

    @property
    def op_mask(self):
        return batch.muscle_mask(self.muscle)

    @property
    def ant_mask(self):
        return batch.muscle_mask(self.antagonist)

    @property
    def carrier_mask(self):
        return batch.muscle_mask(pathological_muscle(self.pathology, self.muscle) or self.muscle)


def _setting(deviation_pd, kind, patient, pathology, procedure, alpha, tone, calibration,
             cap_mm, pulleys, force_law, objective=None, paths=None) -> _Setting:
    from ..checks import choice
    from .arguments import check_pathology_input, check_solver_input, resolve_patient
    from .calibrations import resolve_tone

    tone, _ = resolve_tone(tone, calibration)
    alpha, tone, _ = check_solver_input(alpha, tone, "proxsuite")
    muscle = check_pathology_input(deviation_pd, kind, None)
    check_pathology(pathology)
    choice(procedure, "procedure", PROCEDURES)
    pm = resolve_patient(patient, pulleys, force_law, objective, paths)
    d = float(deviation_pd)
    target = 100.0 * math.tan(0.5 * rad_from_pd(d)) if procedure == "bilateral" else d
    return _Setting(pm, kind, muscle, batch.ANTAGONIST[muscle], d, target, pathology, procedure,
                    float(alpha), float(tone), recession_cap_mm(muscle, cap_mm))


def _nominal(st: _Setting, resection_mm: float = 0.0):
    """(PathologyModel, r* mm, the eye with its pathology) of the nominal eye for one eye's
    share: the plan's own program (:func:`pineye.surgery.planning.run_plan_program`, the
    compiled planner, so r* is the plan's), or the host pipeline with proxsuite
    (stepwise.explain_deviation and the jitted recession fit) where a QP of that program
    fails its KKT test in JAX or the antagonist is resected first (recess-resect)."""
    from .planning import run_plan_program
    from .stepwise import explain_deviation, healthy_activations

    path = None
    if resection_mm == 0.0:
        out, path = run_plan_program(st.pm, st.muscle, st.kind, st.target_pd, st.cap_mm,
                                     st.pathology, st.alpha, st.tone)
    from_program = path is not None
    if not from_program:  # its QP failed, or the eye is resected first
        act = healthy_activations(st.pm, alpha=st.alpha, tone=st.tone).activations
        path = explain_deviation(st.pm, act, st.muscle, st.kind, st.target_pd, st.pathology,
                                 alpha=st.alpha, tone=st.tone, solver="proxsuite")
    sick = jit_with_force_ratio(st.pm.patient, np.asarray(path.pathology_mask),
                                float(path.force_ratio))
    rec = out.recession if from_program else jit_fit_recession(
        jit_resected(sick, st.ant_mask, resection_mm * MM), jnp.asarray(path.activations),
        st.op_mask)
    r_mm, why = read_recession_fit(rec)
    if why is not None:
        raise NoSolutionError(f"{st.muscle} recession for {st.target_pd:g} PD in this eye: {why}",
                              status=Status.AT_BOUND, solver="recession", value=st.deviation_pd)
    return path, r_mm, sick


def _pathology_parameter(st: _Setting, path) -> float:
    return path.offset_rad if st.pathology == "comitant" else path.force_ratio


def describe_pathology_refit(pathology: str, muscle: str) -> str:
    """How each drawn eye's pathology is refitted (one line)."""
    if pathology == "comitant":
        return ("comitant (innervational): each drawn eye's command is its own healthy "
                "command for gaze + an offset, the offset refitted so that it shows the "
                "measured deviation")
    carrier = pathological_muscle(pathology, muscle)
    return (f"{pathology}: {carrier} maximal force refitted in each drawn eye to the measured "
            "deviation, under that eye's healthy command")


@dataclass(frozen=True)
class DrawnEyes:
    """The drawn eyes with their pathology refitted: command (n, 6) and eye (stacked
    Patient, pathology included) per draw; ``valid`` marks the usable draws. The command
    is the one the recession fits hold (comitant: the aligned eye's,
    pineye.model.innervation); ``unoperated_activations`` the eye's before surgery
    (comitant: the twin's command for gaze + offset; else the same)."""

    patients: object  # stacked Patient, unoperated, without pathology (the healthy twins)
    sick: object  # stacked Patient with the pathology's F_max (comitant: = patients)
    activations: jax.Array
    parameter: np.ndarray  # (n,) offset rad (comitant) or force ratio
    valid: np.ndarray
    dropped: dict
    times: dict
    unoperated_activations: jax.Array | None = None


def draw_eyes(st: _Setting, n: int, seed: int, sd=None) -> DrawnEyes:
    """``n`` drawn eyes (batch.virtual_patients, seed) with their pathology refitted to
    the setting's deviation: the comitant offset (batch.fit_comitant) or the carrier's
    force ratio (pathology.fit_force_ratio), all draws at once."""
    t0 = time.perf_counter()
    cohort = batch.virtual_patients(st.pm.patient, n, kind=st.kind, seed=seed,
                                    deviation_range_pd=(st.deviation_pd, st.deviation_pd), sd=sd)
    targets = np.full(n, st.target_rad)
    physical = np.asarray(cohort.physical)
    t_drawn = time.perf_counter()
    times = {"draws": t_drawn - t0}  # the cohort and its physical checks
    if st.pathology == "comitant":  # the QPs inside the comitant fit
        t1 = t_drawn
        fit = batch.ready(batch.batched_fit_comitant(cohort.patients, st.alpha, st.tone, targets))
        act_ok, fitted = np.asarray(fit.qp_ok), np.asarray(fit.converged)
        acts, sick, param = fit.activations, cohort.patients, np.asarray(fit.offset_rad)
        unoperated = fit.unoperated_activations
    else:
        acts, act_ok, _, _ = batch.batch_activations(cohort.patients, alpha=st.alpha,
                                                     tone=st.tone)
        t1 = time.perf_counter()
        acts = jnp.asarray(acts)
        lo, hi = ratio_range_for(st.pathology)
        fit = batch.ready(batch.batched_fit_force_ratio_in(
            cohort.patients, acts, st.carrier_mask, targets, (float(lo), float(hi))))
        fitted = np.asarray(fit.converged) & ~np.asarray(fit.at_bound)
        sick = batch.batched_with_force_ratio(cohort.patients, st.carrier_mask, fit.force_ratio)
        param = np.asarray(fit.force_ratio)
        unoperated = acts
    t2 = time.perf_counter()
    if st.pathology != "comitant":
        times["activations"] = t1 - t_drawn
    times["pathology"] = t2 - t1
    dropped = {"non_physical": int(np.sum(~physical)),
               "activation_failed": int(np.sum(physical & ~act_ok)),
               "no_pathology": int(np.sum(physical & act_ok & ~fitted))}
    return DrawnEyes(cohort.patients, sick, acts, param, physical & act_ok & fitted, dropped,
                     times, unoperated)


def _relative_pd(h_rad, eyes: int):
    """Relative deviation (PD) of ``eyes`` eyes deviating alike by h (rad): the angles add."""
    with np.errstate(invalid="ignore"):
        return np.asarray(pd_from_rad(eyes * np.asarray(h_rad)))


def recession_gradient(pm, kind: str, deviation_pd: float, *, alpha=DEFAULT_ALPHA, tone=None,
                       pathology: str = DEFAULT_PATHOLOGY, nominal=None,
                       resection_mm: float = 0.0) -> dict:
    """dr*/dtheta (mm per SD) of each sampled parameter at the nominal eye (the implicit
    function theorem in forward mode, :func:`_implicit_recession_gradient`), for the
    pathology ``pathology`` explaining ``deviation_pd`` (PD) in this eye (the r* of an
    antagonist already resected by ``resection_mm``).

    Returns {parameter: mm per 1 SD}. ``nominal``: (pathology parameter — the comitant
    offset in rad or the force ratio —, r* in m) of the nominal eye when already computed."""
    from .calibrations import default_tone

    tone = default_tone() if tone is None else float(tone)
    st = _setting(deviation_pd, kind, pm, pathology, "unilateral", alpha, tone, None, None,
                  getattr(pm, "pulleys", "active"), None)
    if nominal is None:
        path, r_mm, _ = _nominal(st, resection_mm)
        nominal = (_pathology_parameter(st, path), r_mm * MM)
    x0, r0 = (jnp.asarray(float(v)) for v in nominal)
    g = np.asarray(_recession_gradient(
        st.pm.patient, st.op_mask, st.ant_mask, st.carrier_mask, st.alpha, st.tone, x0, r0,
        jnp.asarray(resection_mm * MM), comitant=pathology == "comitant"))
    sd = batch.default_sd()
    return {p: float(g[j] * sd[p]) / MM for j, p in enumerate(batch.PERTURBED_PARAMETERS)}


def _procedure_nominal(st: _Setting, resect_cap_mm, criterion, pulleys, force_law,
                       objective=None, paths=None):
    """(r* mm of the nominal eye, its grid option, the fixed resection mm) of the procedure."""
    if st.procedure == "recess-resect":
        from .procedures import plan_recess_resect

        pr = plan_recess_resect(st.deviation_pd, st.kind, patient=st.pm, cap_mm=st.cap_mm,
                                resect_cap_mm=resect_cap_mm, pulleys=pulleys, alpha=st.alpha,
                                tone=st.tone, pathology=st.pathology, force_law=force_law,
                                objective=objective, paths=paths,
                                **({} if criterion is None else {"criterion": criterion}))
        rec, res = pr.doses
        return rec.exact_mm, rec.rounded_mm, res.rounded_mm
    return None, None, 0.0


def dose_uncertainty(deviation_pd: float, kind: str = "exo", *, patient=None, draws=DEFAULT_DRAWS,
                     seed=DEFAULT_SEED, window_mm=DEFAULT_WINDOW_MM, cap_mm=None,
                     gradient: bool = True, procedure: str = "unilateral",
                     sd: dict | None = None, resect_cap_mm=None, criterion=None,
                     options: ModelOptions | None = None,
                     **option_keywords) -> DoseUncertainty:
    """Each candidate dose's distribution of outcomes over ``draws`` drawn eyes (module
    docstring), for ``procedure`` ("unilateral", "bilateral", "recess-resect") with the
    plan's ``pathology``. ``sd``: SDs overriding data/sensitivity_parameters.csv (SI).
    Raises InputError on bad input and NoSolutionError when the nominal eye has no plan.
    ``options``: the model's :class:`~pineye.options.ModelOptions` (its fields may also be
    given as keywords, which override it); the drawn eyes' QPs are solved in JAX, so its
    solver must be the default, "proxsuite"."""
    opts = model_options(options, **option_keywords)
    if opts.solver != "proxsuite":
        raise InputError(f"dose_uncertainty solves the drawn eyes' QPs in JAX (solver "
                         f"'proxsuite'); solver {opts.solver!r} is not available here")
    pulleys, alpha, tone, calibration = opts.pulleys, opts.alpha, opts.tone, opts.calibration
    pathology, force_law, objective, paths = (opts.pathology, opts.force_law, opts.objective,
                                              opts.paths)
    t_start = time.perf_counter()
    times = {}
    n, seed = check_draws(draws, seed)
    st = _setting(deviation_pd, kind, patient, pathology, procedure, alpha, tone, calibration,
                  cap_mm, pulleys, force_law, objective, paths)
    if window_mm is not None:
        candidate_doses(GRID_MM, st.cap_mm, window_mm)  # checks the window
    cap, sign = st.cap_mm, st.sign

    # the nominal eye: the plan's r* (recess-resect: the plan's split)
    r_rr, opt_rr, resection_mm = _procedure_nominal(st, resect_cap_mm, criterion, pulleys,
                                                    force_law, objective, paths)
    path, r_mm, nominal_sick = _nominal(st, resection_mm)
    if r_rr is not None:
        r_mm = r_rr
    nominal_opt = on_grid(r_mm, cap) if opt_rr is None else opt_rr
    if candidate_doses(GRID_MM, cap, None).size == 0:
        raise NoSolutionError(f"no 0.5 mm grid dose lies within the {cap:g} mm cap",
                              status=Status.INFEASIBLE, solver="uncertainty", value=r_mm, bound=cap)
    shown_mm = candidate_doses(nominal_opt, cap, window_mm)
    if shown_mm.size == 0:
        raise NoSolutionError(f"no 0.5 mm grid dose lies within {window_mm:g} mm of the "
                              f"plan's {nominal_opt:g} mm", status=Status.INFEASIBLE,
                              solver="uncertainty", value=nominal_opt, bound=cap)
    doses_m = simulated_doses(shown_mm, cap, window_mm) * MM  # padded: whole blocks
    s_m = jnp.asarray(resection_mm * MM)
    t0 = time.perf_counter()
    times["nominal"] = t0 - t_start

    drawn = draw_eyes(st, n, seed, sd)
    times.update(drawn.times)
    t2 = time.perf_counter()
    # every dose on the nominal eye and the drawn ones, a block of doses a call (the nominal
    # eye first in each: one program for both, not one for a batch of one)
    block = dose_block(cap)
    parts = [batch.ready(_postop_with_nominal(
        nominal_sick, drawn.sick, jnp.asarray(path.activations), drawn.activations,
        st.op_mask, doses_m[k:k + block], st.ant_mask, s_m))
        for k in range(0, doses_m.size, block)]
    h0, h, ok = (np.concatenate([part[j] for part in parts], axis=-1) for j in (0, 2, 3))
    nominal_post = _relative_pd(np.asarray(h0), st.eyes)
    t3 = time.perf_counter()
    times["doses"] = t3 - t2
    brec = batch.ready(_batched_recession_from(
        drawn.sick, drawn.activations, st.op_mask, st.ant_mask, s_m,
        _zero_crossing_m(h, ok, doses_m)))
    t4 = time.perf_counter()
    times["recession"] = t4 - t3

    valid, dropped = drawn.valid, drawn.dropped
    n_valid = int(valid.sum())
    if n_valid == 0:
        raise NoSolutionError(f"none of the {n} drawn eyes has a pathology explaining "
                              f"{st.deviation_pd:g} PD", status=Status.INFEASIBLE, solver="uncertainty",
                              value=st.deviation_pd)
    post = _relative_pd(h, st.eyes)[valid]  # (n_valid, k), + = exo
    ok = np.asarray(ok)[valid]
    options = []
    for j in range(shown_mm.size):
        x, good = post[:, j], ok[:, j]
        xs = x[good]
        signed = sign * x  # + = same kind as the pre-operative deviation
        q = np.quantile(xs, [0.05, 0.5, 0.95]) if xs.size else [math.nan] * 3
        options.append(DoseOutcome(
            recession_mm=float(shown_mm[j]),
            nominal_residual_pd=float(nominal_post[j]),
            mean_pd=float(np.mean(xs)) if xs.size else math.nan,
            sd_pd=float(np.std(xs)) if xs.size else math.nan,
            q05_pd=float(q[0]), q50_pd=float(q[1]), q95_pd=float(q[2]),
            p_within_5=float(np.mean(good & (np.abs(x) <= TIGHT_PD))),
            p_within_10=float(np.mean(good & (np.abs(x) <= SUCCESS_PD))),
            p_over_10=float(np.mean(good & (signed < -OVERCORRECTION_PD))),
            p_under_10=float(np.mean(good & (signed > OVERCORRECTION_PD))),
            n_no_equilibrium=int(np.sum(~good)),
        ))
    best = max(options, key=lambda o: (round(o.p_within_10 * n_valid), round(o.p_within_5 * n_valid),
                                       -abs(o.recession_mm - nominal_opt)))

    r_draws = np.asarray(brec.recession_m)[valid] / MM
    r_ok = np.asarray(brec.converged)[valid] & ~np.asarray(brec.at_bound)[valid]
    grad_terms, sd_lin = [], math.nan
    if gradient:
        g = recession_gradient(st.pm, kind, st.target_pd, alpha=st.alpha, tone=st.tone,
                               pathology=pathology, resection_mm=resection_mm,
                               nominal=(_pathology_parameter(st, path), r_mm * MM))
        sds = batch.default_sd() if sd is None else {**batch.default_sd(), **sd}
        grad_terms = [GradientTerm(p, sds[p], g[p]) for p in batch.PERTURBED_PARAMETERS]
        sd_lin = float(math.sqrt(sum(v * v for v in g.values())))
    t5 = time.perf_counter()
    times["gradient"] = t5 - t4
    return DoseUncertainty(
        patient=patient_label(st.pm), kind=kind, muscle=st.muscle,
        deviation_pd=st.deviation_pd, cap_mm=cap, distribution=DISTRIBUTION, draws=n, seed=seed,
        n_valid=n_valid, dropped=dropped, nominal_recession_mm=r_mm,
        nominal_option_mm=nominal_opt, best_option_mm=best.recession_mm,
        best_differs=abs(best.recession_mm - nominal_opt) > 1e-9, options=options,
        recession_mean_sampled_mm=float(np.mean(r_draws[r_ok])) if r_ok.any() else math.nan,
        recession_sd_sampled_mm=float(np.std(r_draws[r_ok])) if r_ok.any() else math.nan,
        recession_sd_gradient_mm=sd_lin, gradient=grad_terms,
        wall_time_s=time.perf_counter() - t_start, steps=StepInfo.timed(times), procedure=procedure,
        pathology=pathology, pathology_detail=describe_pathology_refit(pathology, st.muscle),
        resection_mm=float(resection_mm))


@dataclass(frozen=True)
class GazeBand:
    """One gaze position over the drawn eyes: the post-operative deviation's mean and SD
    (PD = 100 tan(angle); + horizontal = exo, + vertical = charted eye hyper; torsion deg)."""

    position: str
    horizontal_mean_pd: float
    horizontal_sd_pd: float
    vertical_mean_pd: float
    vertical_sd_pd: float
    torsion_mean_deg: float
    torsion_sd_deg: float


@dataclass(frozen=True)
class NineGazeBand(Record):
    """The nine-gaze table's +-1 SD band: the same drawn eyes as :func:`dose_uncertainty`
    (draws, seed), each with its pathology refitted, operated by the plan's doses."""

    procedure: str
    pathology: str
    recession_mm: float
    resection_mm: float
    draws: int
    seed: int
    n_valid: int
    dropped: dict
    distribution: str
    rows: list


# The mirror image of each nine-gaze position (right <-> left): where the fellow eye, the
# patient eye's mirror image, looks in the patient eye's own frame.
_MIRROR = {"primary": "primary", "right": "left", "left": "right", "up": "up", "down": "down",
           "up-right": "up-left", "up-left": "up-right", "down-right": "down-left",
           "down-left": "down-right"}
@jax.jit
def _operated_draws(sick, op_mask, recession_m, ant_mask, resection_m):
    """The drawn eyes (stacked) with the antagonist resected by ``resection_m`` and the
    operated muscle recessed by ``recession_m`` (m), split over the CPU devices as the
    batched gazes take them."""
    return vmap_over_devices(lambda p: recessed(resected(p, ant_mask, resection_m), op_mask,
                                                recession_m), (0,))(sick)


def nine_gaze_band(deviation_pd: float, kind: str = "exo", *, recession_mm: float,
                   resection_mm: float = 0.0, procedure: str = "unilateral", patient=None,
                   draws=DEFAULT_DRAWS, seed=DEFAULT_SEED, lateral_deg: float = 25.0,
                   vertical_deg=None, pulleys: str = "active", alpha: float = DEFAULT_ALPHA,
                   tone=None, calibration=None, pathology: str = DEFAULT_PATHOLOGY,
                   force_law=None, sd=None, objective=None, paths=None) -> NineGazeBand:
    """Mean and SD over the drawn eyes of the post-operative deviation in each of the nine
    positions (:func:`pineye.solvers.versions.nine_gaze_positions`), for the doses given (mm:
    ``recession_mm`` of the operated muscle — in both eyes for ``procedure="bilateral"`` —
    and ``resection_mm`` of its antagonist for recess-resect). Hering's law as in the table:
    the fellow eye fixes, the command of each gaze is the one holding the drawn eye's
    healthy twin (its activation QP, batch.box_qp) on target — plus the drawn eye's comitant
    offset; bilateral: the fellow is the drawn eye's mirror image, operated alike, and the
    deviations are relative (horizontal and torsion add, vertical subtracts)."""
    from ..checks import number
    from ..solvers.versions import nine_gaze_positions

    n, seed = check_draws(draws, seed)
    positions = nine_gaze_positions(lateral_deg, vertical_deg)
    st = _setting(deviation_pd, kind, patient, pathology, procedure, alpha, tone, calibration,
                  None, pulleys, force_law, objective, paths)
    r = number(recession_mm, "recession (mm of sclera)", 0.0, RECESSION_LIMIT_MM)
    s_mm = number(resection_mm, "resection (mm)", 0.0, MAX_RESECTION_MM)
    drawn = draw_eyes(st, n, seed, sd)
    eyes = _operated_draws(drawn.sick, st.op_mask, r * MM, st.ant_mask, s_mm * MM)
    side = float(st.pm.patient.side)
    h = np.radians([p.horizontal_deg for p in positions]) * side  # this eye's abduction
    v = np.radians([p.vertical_deg for p in positions])
    offset = drawn.parameter if pathology == "comitant" else np.zeros(n)
    gazes = _batched_gazes_own_position if pathology == "comitant" else _batched_gazes
    d, ok = gazes(drawn.patients, eyes, st.alpha, st.tone,
                           jnp.asarray(h[None, :] + offset[:, None]), jnp.asarray(h),
                           jnp.asarray(v))
    d, ok = np.asarray(d), np.asarray(ok)
    if procedure == "bilateral":
        names = [p.name for p in positions]
        m = [names.index(_MIRROR[x]) for x in names]
        d = np.stack([d[..., 0] + d[:, m, 0], d[..., 1] - d[:, m, 1], d[..., 2] + d[:, m, 2]],
                     axis=-1)
        ok = ok & ok[:, m]
    dropped = dict(drawn.dropped)
    dropped["no_gaze_equilibrium"] = int(np.sum(drawn.valid & ~ok.all(axis=1)))
    valid = drawn.valid & ok.all(axis=1)
    if not valid.any():
        raise NoSolutionError(f"none of the {n} drawn eyes has a stable post-operative gaze in "
                              "every position", status=Status.INFEASIBLE, solver="uncertainty", value=st.deviation_pd)
    d = d[valid]
    with np.errstate(invalid="ignore"):
        hp, vp, td = pd_from_rad(d[..., 0]), pd_from_rad(d[..., 1]), np.degrees(d[..., 2])
    rows = [GazeBand(p.name, float(hp[:, j].mean()), float(hp[:, j].std()),
                     float(vp[:, j].mean()), float(vp[:, j].std()),
                     float(td[:, j].mean()), float(td[:, j].std()))
            for j, p in enumerate(positions)]
    return NineGazeBand(procedure, pathology, float(r), float(s_mm), n, seed, int(valid.sum()),
                        dropped, DISTRIBUTION, rows)
