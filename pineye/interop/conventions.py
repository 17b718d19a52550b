r"""Both engines' conventions, and the mapping between them, in one place.

**Frames.** pineye's head frame and OpenSim's ground frame (as the UPAT oculomotor model v4,
Filip, Stanev & Moustakas 2018, arXiv:1807.07332, sets it up) are the same axes, for either
eye: origin at the globe centre, **x anterior**, **y up**, **z toward the subject's right**
(lateral for a right eye, nasal for a left eye). pineye describes a left eye by mirroring
every point in z (``Patient.side = -1``) in that same frame, so no frame change is needed
between the engines, only a translation for an eye whose joint is offset from the ground
origin (UPAT's left eye sits 62 mm to the left).

**Rotation.** pineye: a rotation matrix R (globe frame -> head frame), carried in Pinocchio
by a spherical joint (quaternion [x, y, z, w]). OpenSim (UPAT): a CustomJoint with three
rotational coordinates applied as body-fixed rotations in this order

.. math:: R(q) = R_y(q_1)\, R_z(q_2)\, R_x(q_3)

(q in rad), with q1 = ``r_eye_add_abd``, q2 = ``r_eye_sup_inf``, q3 = ``r_eye_inc_exc``
(``l_eye_*`` for a left eye). pineye's Fick angles (``pineye.rotations``) are
:math:`R = R_y(-\theta) R_z(\varphi) R_x(\psi)` in raw head-frame signs, so

.. math:: q_1 = -\theta, \qquad q_2 = \varphi, \qquad q_3 = \psi .

Clinical signs (pineye.units): abduction = side·θ, elevation = φ, extorsion = side·ψ, with
side = +1 (right) / -1 (left). For a right eye ``r_eye_add_abd`` is therefore **minus** the
abduction (positive = adduction), ``r_eye_sup_inf`` is the elevation and ``r_eye_inc_exc``
is the extorsion; for a left eye ``l_eye_add_abd`` is the abduction, ``l_eye_sup_inf`` the
elevation and ``l_eye_inc_exc`` the intorsion.

**Generalized forces.** The coordinates' axes in the head frame are the columns of

.. math:: J(q) = [\, e_y,\; R_y(q_1) e_z,\; R_y(q_1) R_z(q_2) e_x \,]

(the angular velocity is :math:`\omega = J(q)\,\dot q`), so a head-frame torque τ (N·m) is
the generalized force :math:`Q = J(q)^T \tau` (N·m per rad of each coordinate), and back
:math:`\tau = J(q)^{-T} Q` (J is singular only at q2 = ±90°). OpenSim's muscle moment arm
about a coordinate is the generalized force per newton of tension, :math:`J^T (r \times d)`.

**Orbital tissue.** UPAT applies the tissue per coordinate,
:math:`Q_i = -k_1 q_i - k_3 q_i^3` (an ExpressionBasedCoordinateForce on each coordinate);
pineye applies it to the rotation vector w = log R, :math:`\tau = -k_1 w - k_3 w^{\circ 3}`
(head frame). The two agree for a rotation about a single coordinate axis and differ at
oblique gazes, where log R carries the "false torsion" of Fick coordinates.
:func:`fick_orbital_torque` is UPAT's law as a head-frame torque, for comparisons.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..model.rotations import fick_from_rotation, rot_x, rot_y, rot_z

#: OpenSim coordinate names (UPAT v4), in joint order q1, q2, q3.
COORDINATES = {
    "right": ("r_eye_add_abd", "r_eye_sup_inf", "r_eye_inc_exc"),
    "left": ("l_eye_add_abd", "l_eye_sup_inf", "l_eye_inc_exc"),
}
#: Body and joint names of each eye (UPAT v4).
BODY = {"right": "r_eye", "left": "l_eye"}
JOINT = {"right": "Right_Eye_Joint", "left": "Left_Eye_Joint"}
#: The CustomJoint's rotation axes, in order, in its parent (head/ground) frame.
ROTATION_AXES = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))

#: OpenSim muscle names (UPAT v4, without the r_/l_ prefix) -> pineye muscle names.
MUSCLE_NAMES = {
    "Lateral_Rectus": "LR",
    "Medial_Rectus": "MR",
    "Superior_Rectus": "SR",
    "Inferior_Rectus": "IR",
    "Superior_Oblique": "SO",
    "Inferior_Oblique": "IO",
}
OPENSIM_MUSCLE = {v: k for k, v in MUSCLE_NAMES.items()}
SIDE_PREFIX = {"right": "r_", "left": "l_"}


def _side_sign(side: str) -> float:
    if not isinstance(side, str) or side not in COORDINATES:
        raise ValueError(f"eye side must be 'right' or 'left', got {side!r}")
    return 1.0 if side == "right" else -1.0


def rotation_from_coordinates(q):
    """R = Ry(q1) Rz(q2) Rx(q3) (globe -> head), q the OpenSim coordinates in rad.

    The same for either eye: both engines share the head/ground axes."""
    q = jnp.asarray(q, dtype=float)
    return rot_y(q[0]) @ rot_z(q[1]) @ rot_x(q[2])


def coordinates_from_rotation(R):
    """OpenSim coordinates (q1, q2, q3) in rad of a rotation R: (-θ, φ, ψ) from pineye's
    raw Fick angles (|q2| < 90°)."""
    h, v, t = fick_from_rotation(jnp.asarray(R, dtype=float))
    return jnp.array([-h, v, t])


def clinical_from_coordinates(q, side: str = "right"):
    """(abduction, elevation, extorsion) in rad of OpenSim coordinates q for that eye."""
    s = _side_sign(side)
    q = jnp.asarray(q, dtype=float)
    return jnp.array([-s * q[0], q[1], s * q[2]])


def coordinates_from_clinical(angles, side: str = "right"):
    """OpenSim coordinates (rad) of clinical (abduction, elevation, extorsion) angles (rad)."""
    s = _side_sign(side)
    a = jnp.asarray(angles, dtype=float)
    return jnp.array([-s * a[0], a[1], s * a[2]])


def coordinate_axes(q):
    """J(q) (3, 3): column i is coordinate i's unit rotation axis in the head frame."""
    q = jnp.asarray(q, dtype=float)
    ey, ez, ex = (jnp.asarray(a) for a in (ROTATION_AXES[0], ROTATION_AXES[1], ROTATION_AXES[2]))
    Ry = rot_y(q[0])
    return jnp.stack([ey, Ry @ ez, Ry @ rot_z(q[1]) @ ex], axis=1)


def generalized_from_torque(torque, q):
    """Q = J(q)^T τ: generalized forces (N·m) of a head-frame torque τ (N·m) at q."""
    return coordinate_axes(q).T @ jnp.asarray(torque, dtype=float)


def torque_from_generalized(Q, q):
    """τ = J(q)^{-T} Q: the head-frame torque (N·m) of generalized forces Q (N·m) at q."""
    return jnp.linalg.solve(coordinate_axes(q).T, jnp.asarray(Q, dtype=float))


def fick_orbital_torque(R, k_linear, k_cubic):
    """UPAT's orbital tissue, Q_i = -k1 q_i - k3 q_i^3 per coordinate, as a head-frame torque
    (N·m); k1 in N·m/rad, k3 in N·m/rad^3."""
    q = coordinates_from_rotation(R)
    return torque_from_generalized(-k_linear * q - k_cubic * q**3, q)
