r"""Pulley kinematics: fixed, or active (Demer's coordinated control).

Active rule (Demer 2003, Strabismus 11:49: rectus pulleys move the same antero-posterior
distance as their insertions, the IO pulley half as much as the IR insertion with vertical
gaze; Kono, Clark & Demer 2002, IOVS 43:2179). The implementable form is pineye's own, not a
published formula: pulley i slides along its muscle's unit origin->pulley axis
:math:`\hat a_i`, :math:`P_i(R) = P_{i,0} + s_i(R)\,\hat a_i`, with :math:`s_i` chosen so that its
antero-posterior (x) shift is the coupled insertions' shift:

.. math:: s_i \hat a_{i,x} = \sum_j C_{ij}\, \Delta x_{I_j}(R), \qquad
          \Delta x_{I_j}(R) = [R I_j]_x - I_{j,x}.

C is the patient's ``pulley_coupling``: identity for the recti (each follows its own
insertion), 0.5 from IR for the IO pulley, zero for the SO trochlea. Fixed pulleys: C = 0.
"""

from __future__ import annotations

import jax.numpy as jnp

# An origin->pulley axis that is (nearly) perpendicular to x cannot carry an antero-posterior
# shift; its pulley is then held fixed instead of sliding without bound.
_MIN_AXIS_X = 1e-3


def pulley_axes(patient):
    """Unit origin->pulley axes (6, 3)."""
    axis = patient.pulley - patient.origin
    return axis / jnp.linalg.norm(axis, axis=1, keepdims=True)


def insertion_ap_shift(R, patient):
    """Antero-posterior displacement (m) of each insertion from primary gaze, shape (6,):
    of the unoperated insertion, where the path is held (``Patient.path_anchor``; a
    recession does not move the pulley's coupling, :mod:`pineye.model.paths`)."""
    return (patient.path_anchor @ R.T)[:, 0] - patient.path_anchor[:, 0]


def pulley_slide(R, patient):
    """Slide s_i (m) of each pulley along its origin->pulley axis, shape (6,)."""
    axis_x = pulley_axes(patient)[:, 0]
    target_dx = patient.pulley_coupling @ insertion_ap_shift(R, patient)
    movable = jnp.abs(axis_x) > _MIN_AXIS_X
    return jnp.where(movable, target_dx / jnp.where(movable, axis_x, 1.0), 0.0)


def pulley_positions(R, patient):
    """Pulley positions (6, 3) in the head frame (m) at globe rotation R."""
    return patient.pulley + pulley_slide(R, patient)[:, None] * pulley_axes(patient)
