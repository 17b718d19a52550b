"""The compiled surgical kernels every planner shares: each is ``jax.jit`` of one pure
function, compiled once per process (the costly ones exported across processes where the command line
enables it: :mod:`pineye.exported`) and reused by plans, procedures, cases and studies
(patients are pytrees and muscles one-hot masks, so nothing re-traces between calls).

Units are SI: recessions and resections in m, force ratios dimensionless, angles in rad.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import exported
from ..model.rotations import fick_from_rotation
from ..solvers.equilibrium import equilibrium
from .pathology import fit_force_ratio, with_force_ratio
from .recession import fit_recession, recessed, recession_chord


def resected(patient, muscle_mask, resection_m):
    """The patient with the masked muscle shortened by ``resection_m`` (m): its tendon slack
    length reduced by that much, :math:`l_T \\to l_T - s` (see :mod:`pineye.surgery.procedures`).
    ``muscle_mask`` is one-hot (6,)."""
    return patient.replace(tendon_slack_length=patient.tendon_slack_length
                           - muscle_mask * resection_m)


def simulate_recession_angles(patient, activations, mask, force_ratio, recessions_m,
                              pathology_mask=None, starts=None):
    """Equilibria and clinical angles (rad) after each recession of ``recessions_m`` (k,)
    m of the masked muscle, in the eye whose ``pathology_mask`` muscle (default: the
    recessed one) carries ``force_ratio``: pure JAX, vmapped over the recessions.
    ``activations``: (6,) the command of every recession, or (k, 6) one per recession.
    ``starts``: (k, 3, 3) the rotation each equilibrium's Newton starts from (default
    primary gaze; a start that is not finite is replaced by primary gaze): a start near the
    answer, such as an equilibrium the caller already solved, takes fewer iterations to the
    same equilibrium."""
    sick = with_force_ratio(patient, mask if pathology_mask is None else pathology_mask,
                            force_ratio)
    recessions_m = jnp.asarray(recessions_m, dtype=float)
    commands = jnp.broadcast_to(activations, recessions_m.shape + (6,))
    starts = (jnp.broadcast_to(jnp.eye(3), recessions_m.shape + (3, 3)) if starts is None
              else jnp.where(jnp.all(jnp.isfinite(starts), axis=(-2, -1), keepdims=True),
                             starts, jnp.eye(3)))

    def one(a, r, R0):
        eq = equilibrium(a, recessed(sick, mask, r), R0)
        h, v, t = fick_from_rotation(eq.rotation)
        return eq, jnp.array([patient.side * h, v, patient.side * t])

    return jax.vmap(one)(commands, recessions_m, starts)


jit_fit_force_ratio = jax.jit(fit_force_ratio)
#: exported where the command line enables it (pineye.exported): a fresh ``pineye serve``
#: or procedure plan loads it instead of tracing it (seconds)
jit_fit_recession = exported.program(fit_recession, "fit_recession")
jit_recessed = jax.jit(recessed)
jit_resected = jax.jit(resected)
jit_recession_chord = jax.jit(recession_chord)
jit_with_force_ratio = jax.jit(with_force_ratio)
#: Equilibria and clinical angles (rad) after each recession of ``recessions_m`` (k,) of the
#: masked muscle, in the eye with its fitted pathology: one compiled, vmapped program for
#: every what-if a plan needs (exact, rounded, cap).
jit_simulate_recessions = exported.program(simulate_recession_angles, "simulate_recessions")
