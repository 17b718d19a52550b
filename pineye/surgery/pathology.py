r"""Pathology from the measurement: one muscle's maximal force that explains a deviation.

With the healthy activations :math:`a_h` held fixed, the maximal isometric force of one
horizontal rectus is scaled, :math:`F_{max,m} = k F^0_{max,m}`, until the equilibrium gaze
shows the measured horizontal deviation: :math:`D(k) = \theta_{target}` with
D the Fick horizontal angle of :math:`R^*(k)` (rad, + = abduction). Newton's method on the
equilibrium and k together (:func:`pineye.solvers.equilibrium.fit_gaze`: the torque's
rotation Jacobian and :math:`\partial\tau/\partial k` from one forward-mode sweep a pass,
:math:`\partial D/\partial\delta` in closed form);
steps are limited to ``MAX_STEP`` and k is kept in ``FORCE_RATIO_RANGE``.

``FORCE_RATIO_RANGE = (0.25, 4.0)``: a muscle at a quarter of, or four times, its nominal
strength is far outside the +-15 % (1 SD) spread of maximal force (Schutte 2008); a deviation
that needs more is not explained by one muscle's strength and is reported as an error rather
than extrapolated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..solvers.equilibrium import fit_gaze
from ..model.innervation import composed_command
from ..model.rotations import fick_from_rotation
from ..errors import Status
from ..solving import TOLERANCES, SolverResult, first_status

FORCE_RATIO_RANGE = (0.25, 4.0)
ANGLE_TOLERANCE_RAD = TOLERANCES.force_ratio_rad
MAX_STEP = 0.5


class PathologyFitInfo(NamedTuple):
    """The force-ratio fit's extras (``aux`` of its :class:`SolverResult`, whose ``value``
    is k = F_max / nominal F_max, read also as ``force_ratio``, and whose ``residual`` is
    |D - target| in rad). Status: CONVERGED, INNER_FAILED (the last equilibrium did not
    converge to a stable gaze), AT_BOUND (k pinned at a bound of the range: no force in it
    explains the deviation), MAX_ITERATIONS."""

    rotation: jax.Array  # (3, 3) equilibrium of the pathological eye
    deviation_rad: jax.Array  # achieved horizontal deviation (+ = abduction)
    equilibrium_iterations: jax.Array  # torque sweeps of the joint Newton (one a pass)
    equilibrium_ok: jax.Array  # last equilibrium converged and stable
    at_bound: jax.Array  # the ratio is pinned at a bound of FORCE_RATIO_RANGE
    value_name = "force_ratio"


#: The force-ratio fit's result type: a :class:`~pineye.solving.SolverResult`.
PathologyFit = SolverResult


def with_force_ratio(patient, muscle_mask, ratio):
    """The patient with the masked muscle's F_max multiplied by ``ratio``."""
    return patient.replace(f_max=patient.f_max * (1.0 + (ratio - 1.0) * muscle_mask))


def horizontal_deviation(R, patient):
    """Fick horizontal angle (rad), + = abduction for either eye."""
    return patient.side * fick_from_rotation(R)[0]


def fit_force_ratio(patient, activations, muscle_mask, target_rad,
                    ratio_range=FORCE_RATIO_RANGE) -> PathologyFit:
    """D(k) = target (see module docstring) by Newton on the gaze and k together
    (:func:`pineye.solvers.equilibrium.fit_gaze`, from k = 1 and primary gaze). Pure JAX:
    jit/vmap friendly.

    ``muscle_mask`` is a one-hot (6,) array selecting the muscle (so one compilation serves
    every muscle).
    """
    lo, hi = ratio_range
    fit = fit_gaze(activations, lambda k: with_force_ratio(patient, muscle_mask, k), 1.0,
                   (lo, hi), target_rad, patient.side, max_step=MAX_STEP,
                   tolerance_rad=ANGLE_TOLERANCE_RAD, step_tolerance=0.0)
    ratio = fit.value
    ok = (fit.status != Status.INNER_FAILED) & (fit.status != Status.DIVERGED)
    residual = fit.residual
    at_bound = (ratio <= lo) | (ratio >= hi)
    off = ~(residual <= 10 * ANGLE_TOLERANCE_RAD)
    status = first_status((~ok, Status.INNER_FAILED), (off & at_bound, Status.AT_BOUND),
                          (off, Status.MAX_ITERATIONS))
    return SolverResult(ratio, status, fit.iterations, residual,
                        PathologyFitInfo(fit.rotation, horizontal_deviation(fit.rotation, patient),
                                         fit.iterations, ok, at_bound))


# ----------------------------------------------------------------------------- comitant


def comitant_command(patient, alpha, tone, offset_rad, vertical_offset_rad=0.0):
    r"""The comitant (innervational) pathology's command in primary gaze, pure JAX: the
    activations (6,) holding the healthy twin at abduction ``offset_rad`` and elevation
    ``vertical_offset_rad`` (rad, clinical signs; the Listing rotation of those Fick
    angles), solved in JAX; returns the QP as
    :func:`pineye.solvers.boxqp.gaze_activations` does: (A (3, 6) N·m per unit
    activation, b (3,) N·m, the activations (6,), the KKT test passed, the KKT residual).
    The one definition of what the unoperated comitant eye receives (:func:`fit_comitant`,
    which every compiled, batched and uncertainty planner runs, calls it, at offset 0 for
    its own position's command); once aligned its cyclovertical share is its own
    position's (:func:`aligned_command`)."""
    from ..solvers.boxqp import gaze_activations
    from ..solvers.versions import listing_rotation_array

    R = listing_rotation_array(offset_rad, vertical_offset_rad, patient.side)
    return gaze_activations(patient, alpha, tone, R)


def aligned_command(command, own_position_command):
    r"""The comitant eye's command once aligned, the one the recession fits hold
    (:mod:`pineye.model.innervation`): the horizontal recti's (LR, MR) activations of
    ``command`` (:func:`comitant_command` for primary gaze + offset: vergence innervation
    is horizontal), the cyclovertical muscles' of ``own_position_command`` (the twin's
    command for the aligned eye's own position, primary gaze at the offset's elevation).
    Before surgery the eye sits at the offset, where the two coincide: ``command`` is the
    unoperated eye's whole command. (6,) each, numpy or JAX."""
    return composed_command(command, own_position_command)


class ComitantFitInfo(NamedTuple):
    """The comitant fit's extras (``aux`` of its :class:`SolverResult`, whose ``value`` is
    the command's abduction offset in rad, exo +, read also as ``offset_rad``, and whose
    ``residual`` is |D - target| in rad). Status: CONVERGED, INNER_FAILED (the command's QP
    failed its KKT test or the eye has no stable gaze under it), MAX_ITERATIONS."""

    activations: jax.Array  # (6,) the aligned eye's command (aligned_command), the fits'
    unoperated_activations: jax.Array  # (6,) the twin's command holding gaze + offset
    rotation: jax.Array  # primary-gaze equilibrium of the eye under the unoperated command
    deviation_rad: jax.Array  # its horizontal deviation (+ = abduction)
    qp_ok: jax.Array  # the command's QP solution passed the KKT test
    # the own position's QP (the twin holding primary gaze at the offset's elevation, whose
    # cyclovertical share the aligned command takes): A (3, 6) N·m per unit activation,
    # b (3,) N·m, its activations (6,), its KKT test and residual (gaze_activations')
    own_position_qp: tuple
    value_name = "offset_rad"


#: The comitant fit's result type: a :class:`~pineye.solving.SolverResult`.
ComitantFit = SolverResult


def fit_comitant(patient, alpha, tone, target_rad, vertical_offset_rad=0.0) -> SolverResult:
    r"""The comitant pathology of one eye, pure JAX (jit, vmap): the command
    :math:`a(\delta)` of :func:`comitant_command` and the fixed-point iteration
    :math:`\delta \leftarrow \delta - (D(\delta) - D_{meas})` on the primary-gaze
    equilibrium :math:`D(\delta)` of the eye under it, from :math:`\delta = D_{meas}`
    (rad); each equilibrium warm-started from the previous one. The QP's residual torque
    (alpha trades torque for effort) leaves the eye ~1e-4 PD short of the offset, and
    :math:`dD/d\delta \approx 1`, so the plain fixed point converges in 2-3 steps: a
    Newton or Anderson step (optimistix) would not take fewer, and costs a derivative of
    the QP. Kept as this loop for that reason.

    The fitted command is the unoperated eye's (``unoperated_activations``);
    ``activations`` is the aligned eye's (:func:`aligned_command`), with the cyclovertical
    share of the own position's command (the twin's for primary gaze at the offset's
    elevation), which the loop's pass 0 solves at its one QP site (``own_position_qp``:
    for no vertical offset, the healthy primary-gaze QP a plan reports). One site for the
    two QPs (their second copy, after the loop, was the plan program's largest
    duplicate): the comitant plan program's optimised HLO 24,279 -> 21,745 lines, its XLA
    compilation 7.2-8.0 -> 5.1-6.3 s (three alternations, 2-core machine), 369 -> 334
    kernels a call, the same numbers (benchmarks/regression.py)."""
    from ..solvers.equilibrium import equilibrium_without_tangent

    target = jnp.asarray(target_rad, float)

    def body(state):
        # pass 0: the own position's command (offset 0); pass 1 the offset D_meas from the
        # identity; pass n > 1 the fixed-point step from the last equilibrium
        offset, _, R, k, error, ok, qp_ok, own = state
        offset = jnp.where(k == 0, 0.0, jnp.where(k == 1, target, offset - error))
        R0 = jnp.where(k <= 1, jnp.eye(3), R)
        A, b, a, a_ok, kkt = comitant_command(patient, alpha, tone, offset,
                                              vertical_offset_rad)
        eq = equilibrium_without_tangent(a, patient, R0)
        error = jnp.where(k == 0, 0.0,
                          patient.side * fick_from_rotation(eq.rotation)[0] - target_rad)
        own = jax.tree.map(lambda new, old: jnp.where(k == 0, new, old),
                           (A, b, a, a_ok, kkt), own)
        ok = jnp.where(k == 0, a_ok, a_ok & eq.converged & eq.stable)
        return offset, a, eq.rotation, k + 1, error, ok, a_ok, own

    def cond(state):
        _, _, _, k, error, ok, _, _ = state
        return (k <= 1) | ((jnp.abs(error) > TOLERANCES.comitant_rad)
                           & (k - 1 < TOLERANCES.max_iterations) & ok)

    # one evaluation site (one compiled copy of the QP and the equilibrium): the state
    # starts before the first evaluation
    own0 = (jnp.zeros((3, 6)), jnp.zeros(3), jnp.zeros(6), jnp.asarray(True), jnp.asarray(0.0))
    init = (target, jnp.zeros(6), jnp.eye(3), jnp.asarray(0, dtype=jnp.int32),
            jnp.zeros_like(target), jnp.asarray(True), jnp.asarray(True), own0)
    offset, a, R, k, error, ok, qp_ok, own = jax.lax.while_loop(cond, body, init)
    own_ok = own[3]
    qp_ok, ok = qp_ok & own_ok, ok & own_ok
    aligned = aligned_command(a, own[2])
    residual = jnp.abs(error)
    status = first_status((~ok, Status.INNER_FAILED),
                          (~(residual <= TOLERANCES.comitant_rad), Status.MAX_ITERATIONS))
    return SolverResult(offset, status, k - 1, residual,
                        ComitantFitInfo(aligned, a, R, error + target_rad, qp_ok, own))


# ----------------------------------------------------------------------------- kinds
#
# Three kinds of pathology (issue 13), named in every plan:
#
# * ``comitant`` (innervational; the default for basic exotropia and esotropia): normal
#   muscles, abnormal innervation, the accepted nature of comitant strabismus. The patient's
#   eye receives, in every gaze, the healthy command for that gaze plus the deviation: the
#   command holding the healthy twin at abduction theta + delta, delta = +-atan(PD/100)
#   (exo +), for its horizontal recti, and the command of the eye's own orbital position
#   for its cyclovertical muscles (vergence innervation is horizontal; vertical fusion holds
#   the eye at the target's elevation: pineye.model.innervation). Nothing is fitted: the
#   unoperated eye sits at delta in every horizontal gaze. The surgery then changes the
#   muscles, and the cyclovertical share follows the eye to where the surgery puts it.
# * ``overacting``: the operated muscle's F_max scaled up, the healthy command (the seed
#   paper's; :func:`fit_force_ratio`).
# * ``paretic``: the antagonist of the operated muscle weak, its F_max scaled down (a sixth
#   nerve palsy is an LR paresis: esotropia, operated on the MR), the healthy command.

from ..choices import DEFAULT_PATHOLOGY, PATHOLOGIES  # noqa: E402
ANTAGONIST = {"LR": "MR", "MR": "LR"}
# A paretic muscle keeps between 2 % and all of its nominal strength (a complete palsy keeps
# passive, not active, force: the lower end stands for it).
PARETIC_RATIO_RANGE = (0.02, 1.0)


def check_pathology(name) -> str:
    from ..errors import InputError

    if not isinstance(name, str) or name not in PATHOLOGIES:
        raise InputError(f"pathology must be one of {', '.join(PATHOLOGIES)}, got {name!r}")
    return name


def pathological_muscle(pathology: str, operated: str) -> str | None:
    """The muscle whose strength carries the pathology (None for the innervational kind)."""
    if pathology == "comitant":
        return None
    if pathology == "paretic":
        return ANTAGONIST[operated]
    return operated


def ratio_range_for(pathology: str):
    return PARETIC_RATIO_RANGE if pathology == "paretic" else FORCE_RATIO_RANGE
