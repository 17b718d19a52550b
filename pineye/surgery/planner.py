r"""The compiled planner: a whole one-muscle plan as one jitted program over the patient pytree.

:func:`plan_program` runs, inside one XLA program (no host round trip, nothing eager):

1. the healthy activations holding primary gaze: the activation QP solved by the JAX
   active-set method (:func:`pineye.solvers.boxqp.gaze_activations`, KKT-checked; for the
   comitant pathology, the pass 0 of its fit, which holds the program's one QP site);
2. the pathology explaining the measured deviation :math:`D_{meas} = \pm\arctan(PD/100)`:
   ``"comitant"``, the command of :func:`pineye.surgery.pathology.comitant_command` with its
   offset fitted (:func:`~pineye.surgery.pathology.fit_comitant`): the unoperated eye's
   command, and the aligned eye's (:func:`~pineye.surgery.pathology.aligned_command`: the
   horizontal recti's share of it, the cyclovertical muscles' of the healthy primary-gaze
   command of step 1; :mod:`pineye.model.innervation`), which steps 3-4 hold; ``"overacting"`` or
   ``"paretic"``, the carrier's force ratio (:func:`~pineye.surgery.pathology.fit_force_ratio`);
3. the recession r* zeroing the deviation (:func:`pineye.surgery.recession.fit_recession`)
   and its chord (m);
4. the three what-ifs of a plan: the equilibria after r*, after r* on the 0.5 mm grid (not
   beyond the cap) and after the cap (when r* exceeds it; r* again otherwise), and two
   recessions given by the caller (the what-if of :func:`pineye.surgery.planning.simulate`),
   and the unoperated eye under its own command (no recession: the measured deviation);
   each Newton starts from the nearer in dose of the equilibria steps 2 and 3 solved (the
   unoperated eye's, the one after r*).

Every solve returns a :class:`~pineye.solving.SolverResult`; the host reads the
whole :class:`PlanProgramResult` in one transfer and raises the error of the first step
whose status is not CONVERGED (:func:`pineye.surgery.planning.plan`). The only static
argument is whether the pathology is comitant (it chooses which fit is traced; overacting
and paretic differ only in data: the carrier's mask and range); the patient, the
deviation, the masks, the cap, alpha and tone are data, so one compilation per kind serves
every plan. Steps 1-3 are one function, :func:`plan_recession` (the plan program adds
step 4 to it); vmapped over a batch of patients (:data:`batched_plan_recession`, with at most
the equilibrium after r*) it serves the virtual cohorts and the sensitivity study, which read
no other what-if.

A plan whose healthy or comitant QP fails its KKT test in JAX is re-planned by the host
pipeline with proxsuite (the reference solver); the tests compare the two on every
activation.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import exported
from ..parallel import vmap_over_devices
from ..solvers.boxqp import gaze_activations
from ..solving import SolverResult
from ..units import MM
from .kernels import simulate_recession_angles
from .operations import GRID_MM
from .pathology import fit_comitant, fit_force_ratio, with_force_ratio
from .recession import fit_recession, recession_chord


class PlanProgramResult(NamedTuple):
    """Everything one plan computes (arrays, SI: m, rad, N·m; leading batch axis under vmap)."""

    healthy_activations: jax.Array  # (6,) activations holding primary gaze (healthy eye)
    healthy_residual_torque_nm: jax.Array  # (3,) A a + b at them
    healthy_kkt: jax.Array  # the box-QP KKT residual (scaled N·mm units)
    healthy_qp_ok: jax.Array  # it passed the KKT test
    pathology: SolverResult  # the comitant offset or the force ratio fit
    patient_activations: jax.Array  # (6,) the patient's command in primary gaze, aligned
    unoperated_activations: jax.Array  # (6,) its command before surgery (comitant: gaze +
    # offset for all six muscles; else the same as patient_activations)
    force_ratio: jax.Array  # the carrier's F_max / nominal (1 for comitant)
    recession: SolverResult  # r* (m of sclera)
    recession_chord_m: jax.Array  # the chord of r* (m)
    simulated_m: jax.Array  # (5,) the simulated recessions: r*, rounded, cap-or-r*, extra (m)
    exceeds_cap: jax.Array  # r* > cap
    equilibria: SolverResult  # (6,) equilibria after each simulated recession, then of
    # the unoperated eye under unoperated_activations
    angles_rad: jax.Array  # (6, 3) their (horizontal, vertical, torsion) angles, clinical signs


def on_grid_array(value_mm, cap_mm):
    """:func:`pineye.surgery.operations.on_grid` in JAX: ``value_mm`` on the 0.5 mm grid
    (halves up), not beyond ``cap_mm`` (mm)."""
    top = jnp.floor(cap_mm / GRID_MM + 1e-9) * GRID_MM
    return jnp.minimum(jnp.floor(value_mm / GRID_MM + 0.5 + 1e-12) * GRID_MM, top)


class RecessionProgramResult(NamedTuple):
    """Steps 1-3 of a plan (:func:`plan_recession`; arrays, SI; leading batch axis under
    vmap): the fields of :class:`PlanProgramResult` of the same names, and ``check`` /
    ``check_angles_rad``, the equilibrium after r* and its (horizontal, vertical,
    torsion) angles (rad, clinical signs), or None when not asked for."""

    healthy_activations: jax.Array
    healthy_residual_torque_nm: jax.Array
    healthy_kkt: jax.Array
    healthy_qp_ok: jax.Array
    pathology: SolverResult
    patient_activations: jax.Array
    unoperated_activations: jax.Array
    force_ratio: jax.Array
    pathology_mask: jax.Array  # (6,) one-hot of the muscle carrying force_ratio
    recession: SolverResult
    recession_chord_m: jax.Array
    check: SolverResult | None = None
    check_angles_rad: jax.Array | None = None


def plan_recession(patient, target_rad, mask, carrier_mask, ratio_range, alpha, tone,
                   comitant: bool, check: bool = False) -> RecessionProgramResult:
    """Steps 1-3 of :func:`plan_program` (the healthy activations, the pathology, r* and its
    chord), the same operations; ``check`` (static): also the equilibrium after r* (the
    first of the plan's what-ifs). Arguments as :func:`plan_program`'s."""
    if comitant:  # the fit's pass 0 is the healthy primary-gaze QP (its own position's)
        fit = fit_comitant(patient, alpha, tone, target_rad)
        A, b, healthy, qp_ok, kkt = fit.own_position_qp
        acts, ratio, pmask = fit.activations, jnp.asarray(1.0), mask
        unoperated = fit.unoperated_activations
    else:
        A, b, healthy, qp_ok, kkt = gaze_activations(patient, alpha, tone)
        fit = fit_force_ratio(patient, healthy, carrier_mask, target_rad,
                              (ratio_range[0], ratio_range[1]))
        acts, ratio, pmask = healthy, fit.value, carrier_mask
        unoperated = healthy
    sick = with_force_ratio(patient, pmask, ratio)
    rec = fit_recession(sick, acts, mask)
    eq = angles = None
    if check:
        eqs, angles = simulate_recession_angles(patient, acts[None], mask, ratio,
                                                rec.value[None], pmask, rec.rotation[None])
        eq, angles = jax.tree.map(lambda x: x[0], eqs), angles[0]
    return RecessionProgramResult(healthy, A @ healthy + b, kkt, qp_ok, fit, acts, unoperated,
                                  ratio, jnp.asarray(pmask, dtype=float), rec,
                                  recession_chord(patient, mask, rec.value), eq, angles)


def plan_program(patient, target_rad, mask, carrier_mask, ratio_range, cap_mm, alpha, tone,
                 extra_m, comitant: bool) -> PlanProgramResult:
    """One plan (module docstring), pure JAX. ``target_rad``: the measured horizontal
    deviation (rad, + = exo); ``mask``: one-hot (6,) of the operated muscle;
    ``carrier_mask``: one-hot of the muscle carrying the force ratio (ignored for
    comitant); ``ratio_range``: (2,) its bounds; ``cap_mm``: the recession cap (mm);
    ``comitant`` (static): the comitant pathology (True) or a force ratio of the carrier
    (False: overacting or paretic, which differ only in carrier and range)."""
    core = plan_recession(patient, target_rad, mask, carrier_mask, ratio_range, alpha, tone,
                          comitant)
    r_mm = core.recession.value * 1e3
    exceeds = r_mm > cap_mm
    simulated = jnp.concatenate([jnp.stack([r_mm, on_grid_array(r_mm, cap_mm),
                                            jnp.where(exceeds, cap_mm, r_mm)]) * MM,
                                 jnp.asarray(extra_m, dtype=float)])
    # one vmapped equilibrium per (command, recession): the plan's under the aligned
    # command, then the unoperated eye under its own
    commands = jnp.concatenate([jnp.broadcast_to(core.patient_activations,
                                                 (simulated.shape[0], 6)),
                                core.unoperated_activations[None, :]])
    # each Newton starts from the nearer (in dose) of the two equilibria already solved:
    # the unoperated eye's (0 mm, the pathology fit's) and the one after r* (the recession
    # fit's); the unoperated eye from its own
    before, after = core.pathology.rotation, core.recession.rotation
    nearer_r = jnp.abs(simulated - core.recession.value) <= jnp.abs(simulated)
    starts = jnp.concatenate([jnp.where(nearer_r[:, None, None], after, before),
                              before[None]])
    eqs, angles = simulate_recession_angles(patient, commands, mask, core.force_ratio,
                                            jnp.concatenate([simulated, jnp.zeros(1)]),
                                            core.pathology_mask, starts)
    shared = {k: v for k, v in core._asdict().items() if k in PlanProgramResult._fields}
    return PlanProgramResult(**shared, simulated_m=simulated, exceeds_cap=exceeds,
                             equilibria=eqs, angles_rad=angles)


#: The compiled planner (static: whether the pathology is comitant).
#: the plan program jitted; exported and reloaded across processes where the command line
#: enables it (pineye.exported)
#: compiled at LLVM's -O1 (exported.FIRST_USE_OPTIONS: the cold start's compilation)
jit_plan_program = exported.program(plan_program, "plan_program", static_argnames=("comitant",),
                                    compiler_options=exported.FIRST_USE_OPTIONS)


@partial(jax.jit, static_argnames=("comitant", "check"))
def batched_plan_recession(patients, targets_rad, mask, carrier_mask, ratio_range, alpha,
                           tone, comitant: bool, check: bool = False) -> RecessionProgramResult:
    """:func:`plan_recession` over a stacked batch (one compiled, vmapped program, the batch
    split over the CPU devices: :func:`pineye.parallel.vmap_over_devices`): what the
    batch and the sensitivity study read of a plan, without the plan's other what-ifs (the
    rounded and capped recessions, the unoperated eye): the same r* and force ratios as
    :func:`plan_program` under vmap, in less time and a smaller program to compile."""
    one = partial(plan_recession, comitant=comitant, check=check)
    return vmap_over_devices(one, (0, 0, None, None, None, None, None))(
        patients, targets_rad, mask, carrier_mask, ratio_range, alpha, tone)
