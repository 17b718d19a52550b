r"""Pathology from the measurement: one muscle's maximal force that explains a deviation.

With the healthy activations :math:`a_h` held fixed, the maximal isometric force of one
horizontal rectus is scaled, :math:`F_{max,m} = k F^0_{max,m}`, until the equilibrium gaze
shows the measured horizontal deviation: :math:`D(k) = \theta_{target}` with
D the Fick horizontal angle of :math:`R^*(k)` (rad, + = abduction). Newton's method on k with
:math:`dD/dk` from implicit differentiation through the equilibrium
(:mod:`pineye.equilibrium`; :func:`deviation_slope`), each equilibrium warm-started from the previous one; steps are
limited to ``MAX_STEP`` and k is kept in ``FORCE_RATIO_RANGE``.

``FORCE_RATIO_RANGE = (0.25, 4.0)``: a muscle at a quarter of, or four times, its nominal
strength is far outside the +-15 % (1 SD) spread of maximal force (Schutte 2008); a deviation
that needs more is not explained by one muscle's strength and is reported as an error rather
than extrapolated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..solvers.equilibrium import equilibrium
from ..model.plant import net_torque
from ..model.rotations import fick_from_rotation

FORCE_RATIO_RANGE = (0.25, 4.0)
ANGLE_TOLERANCE_RAD = 1e-10
MAX_ITERATIONS = 40
MAX_STEP = 0.5


class PathologyFit(NamedTuple):
    force_ratio: jax.Array  # k = F_max / nominal F_max of the muscle
    rotation: jax.Array  # (3, 3) equilibrium of the pathological eye
    deviation_rad: jax.Array  # achieved horizontal deviation (+ = abduction)
    iterations: jax.Array
    equilibrium_iterations: jax.Array  # Newton iterations of every equilibrium solve, summed
    converged: jax.Array  # |D - target| < ANGLE_TOLERANCE_RAD at a converged, stable gaze
    equilibrium_ok: jax.Array  # last equilibrium converged and stable
    at_bound: jax.Array  # the ratio is pinned at a bound of FORCE_RATIO_RANGE


def with_force_ratio(patient, muscle_mask, ratio):
    """The patient with the masked muscle's F_max multiplied by ``ratio``."""
    return patient.replace(f_max=patient.f_max * (1.0 + (ratio - 1.0) * muscle_mask))


def horizontal_deviation(R, patient):
    """Fick horizontal angle (rad), + = abduction for either eye."""
    return patient.side * fick_from_rotation(R)[0]


def deviation_slope(eq, activations, patient, muscle_mask, ratio=1.0):
    r"""dD/dk at an equilibrium of the eye whose masked muscle has ``ratio`` x its nominal
    F_max (``patient`` is the nominal eye), by the implicit function theorem.

    :math:`\partial\tau/\partial k` is the forward-mode derivative of the net torque at the
    fixed rotation :math:`R^*` (exact for either force law: under the LTI law the tension's
    stiffness term K (L - L_p) does not scale with F_max, so the torque is not proportional
    to it); the equilibrium moves by :math:`d\delta = -J^{-1}\partial\tau/\partial k`
    (J from the Newton solve) and the gaze g = R e_x by :math:`dg = d\delta \times g`, so
    :math:`dD = s (g_x dg_z - g_z dg_x) / (g_x^2 + g_z^2)`, s the side. Same value as
    forward-mode differentiation through :func:`pineye.equilibrium.equilibrium` (tested),
    without tracing a derivative of the Newton solve.
    """
    R = eq.rotation
    _, dtau = jax.jvp(lambda k: net_torque(R, activations, with_force_ratio(patient, muscle_mask, k)),
                      (jnp.asarray(ratio, dtype=float),), (jnp.asarray(1.0),))
    d_delta = -jnp.linalg.solve(eq.jacobian, dtau)
    g = R[:, 0]
    dg = jnp.cross(d_delta, g)
    return patient.side * (g[0] * dg[2] - g[2] * dg[0]) / (g[0] ** 2 + g[2] ** 2)


def fit_force_ratio(patient, activations, muscle_mask, target_rad,
                    ratio_range=FORCE_RATIO_RANGE) -> PathologyFit:
    """Newton solve of D(k) = target (see module docstring). Pure JAX: jit/vmap friendly.

    ``muscle_mask`` is a one-hot (6,) array selecting the muscle (so one compilation serves
    every muscle).
    """
    lo, hi = ratio_range

    def deviation_at(ratio, R0):
        eq = equilibrium(activations, with_force_ratio(patient, muscle_mask, ratio), R0)
        return horizontal_deviation(eq.rotation, patient), eq

    def step(state):
        ratio, R, k, _, _, newton = state
        dev, eq = deviation_at(ratio, R)
        ddev = deviation_slope(eq, activations, patient, muscle_mask, ratio)
        error = dev - target_rad
        raw = -error / jnp.where(jnp.abs(ddev) > 1e-12, ddev, 1e-12)
        new = jnp.clip(ratio + jnp.clip(raw, -MAX_STEP, MAX_STEP), lo, hi)
        ok = eq.converged & eq.stable
        return new, eq.rotation, k + 1, error, ok, newton + eq.iterations

    def cond(state):
        _, _, k, error, ok, _ = state
        return (jnp.abs(error) > ANGLE_TOLERANCE_RAD) & (k < MAX_ITERATIONS) & ok

    init = (jnp.asarray(1.0), jnp.eye(3), 0, jnp.asarray(jnp.inf), jnp.asarray(True), 0)
    ratio, R, k, _, _, newton = jax.lax.while_loop(cond, step, init)
    # Evaluate where the loop stopped: the reported state is the one the criterion judged.
    dev, eq = deviation_at(ratio, R)
    ok = eq.converged & eq.stable
    converged = ok & (jnp.abs(dev - target_rad) <= 10 * ANGLE_TOLERANCE_RAD)
    at_bound = (ratio <= lo) | (ratio >= hi)
    return PathologyFit(ratio, eq.rotation, dev, k, newton + eq.iterations, converged, ok,
                        at_bound)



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

PATHOLOGIES = ("comitant", "overacting", "paretic")
DEFAULT_PATHOLOGY = "comitant"
ANTAGONIST = {"LR": "MR", "MR": "LR"}
# A paretic muscle keeps between 2 % and all of its nominal strength (a complete palsy keeps
# passive, not active, force: the lower end stands for it).
PARETIC_RATIO_RANGE = (0.02, 1.0)


def check_pathology(name) -> str:
    from ..errors import InputError

    if name not in PATHOLOGIES:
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
