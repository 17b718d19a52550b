r"""Pinocchio kinematics of a patient: frames and Jacobians, the model's source of truth.

An :class:`EyeConfiguration` (after pink's ``Configuration``) binds a model to one globe
rotation and computes, once, the forward kinematics of every frame and the joint Jacobians.
For a point force f (head frame, N) at an insertion frame with linear Jacobian
:math:`J_{lin}` (LOCAL_WORLD_ALIGNED), :math:`J_{lin}^T f` is the moment (N·m) about the
globe centre expressed in the globe frame, :math:`R^T (R I \times f)`.

**Why JAX computes the plant and Pinocchio checks it.** Every solver of the package (the
equilibrium on SO(3), the activation QP, the pathology and recession fits) needs the net
torque and its derivatives many times per plan, under ``jit`` and ``vmap`` and through
implicit differentiation. Pinocchio's kinematics run in C++ outside JAX's trace: calling them
on the hot path would break compilation and batching and would give no gradients with respect
to the patient's parameters (insertions, pulleys, globe shape). The insertions' positions and
moment arms are therefore computed in closed form in JAX (:mod:`pineye.model.plant`), and this
module is the reference they are held to: the URDF eye loaded with a spherical joint, frames
found by name, Jacobians from Pinocchio, compared with the JAX core to round-off in CI
(``tests/test_plant.py``, ``tests/test_properties.py``: the bundled eye and its mirror).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def quaternion_from_rotation(R) -> np.ndarray:
    """Spherical-joint configuration [x, y, z, w] of a rotation matrix."""
    return pin.Quaternion(np.asarray(R, dtype=float)).normalized().coeffs().copy()


class EyeConfiguration:
    """Frames and Jacobians of a patient model at globe rotation R (globe -> head)."""

    def __init__(self, model: pin.Model, R):
        self.model = model
        self.data = model.createData()
        self.q = quaternion_from_rotation(R)
        pin.framesForwardKinematics(model, self.data, self.q)
        pin.computeJointJacobians(model, self.data, self.q)

    def frame_id(self, name: str) -> int:
        fid = self.model.getFrameId(name)
        if fid >= len(self.model.frames):
            raise KeyError(f"no frame named {name!r} in the patient model")
        return fid

    def position(self, name: str) -> np.ndarray:
        """Head-frame position (m) of a frame."""
        return self.data.oMf[self.frame_id(name)].translation.copy()

    def linear_jacobian(self, name: str) -> np.ndarray:
        """3x3 linear Jacobian (m/rad) of a frame's origin w.r.t. the joint velocity."""
        J = pin.getFrameJacobian(self.model, self.data, self.frame_id(name),
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return J[:3, :].copy()

    def moment_of_point_forces(self, forces: dict[str, np.ndarray]) -> np.ndarray:
        """Sum of J_lin^T f over frames: moment about the centre, globe frame (N·m)."""
        return sum(self.linear_jacobian(name).T @ np.asarray(f) for name, f in forces.items())
