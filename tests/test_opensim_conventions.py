"""The one mapping between OpenSim's (UPAT v4) coordinates and pineye's rotations."""

from __future__ import annotations

import numpy as np
import pytest

from pineye.interop import conventions as cv
from pineye.model.plant import orbital_torque
from pineye.model.rotations import exp_so3, fick_from_rotation, rotation_from_fick


def test_order_is_ry_rz_rx():
    q = np.array([0.3, -0.2, 0.1])
    R = np.asarray(cv.rotation_from_coordinates(q))
    c, s = np.cos, np.sin
    Ry = np.array([[c(q[0]), 0, s(q[0])], [0, 1, 0], [-s(q[0]), 0, c(q[0])]])
    Rz = np.array([[c(q[1]), -s(q[1]), 0], [s(q[1]), c(q[1]), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, c(q[2]), -s(q[2])], [0, s(q[2]), c(q[2])]])
    np.testing.assert_allclose(R, Ry @ Rz @ Rx, atol=1e-15)


def test_q1_is_minus_pineye_horizontal():
    h, v, t = 0.25, -0.1, 0.05
    q = np.asarray(cv.coordinates_from_rotation(rotation_from_fick(h, v, t)))
    np.testing.assert_allclose(q, [-h, v, t], atol=1e-14)
    np.testing.assert_allclose(np.asarray(fick_from_rotation(cv.rotation_from_coordinates(q))),
                               [h, v, t], atol=1e-14)


def test_signs_right_eye():
    # r_eye_add_abd > 0 turns a right eye's gaze nasally (-z): adduction.
    g = np.asarray(cv.rotation_from_coordinates([0.2, 0, 0]))[:, 0]
    assert g[2] < 0
    # r_eye_sup_inf > 0 elevates.
    assert np.asarray(cv.rotation_from_coordinates([0, 0.2, 0]))[1, 0] > 0
    # r_eye_inc_exc > 0 turns the 12 o'clock limbus temporally (+z): extorsion.
    top = np.asarray(cv.rotation_from_coordinates([0, 0, 0.2])) @ np.array([0, 1.0, 0])
    assert top[2] > 0
    np.testing.assert_allclose(np.asarray(cv.clinical_from_coordinates([0.2, 0.1, 0.05])),
                               [-0.2, 0.1, 0.05])


def test_signs_left_eye():
    # Same axes; the left eye is mirrored in z, so l_eye_add_abd > 0 is abduction and
    # l_eye_inc_exc > 0 intorsion.
    np.testing.assert_allclose(np.asarray(cv.clinical_from_coordinates([0.2, 0.1, 0.05], "left")),
                               [0.2, 0.1, -0.05])
    a = np.array([0.3, -0.1, 0.02])
    for side in ("right", "left"):
        back = cv.clinical_from_coordinates(cv.coordinates_from_clinical(a, side), side)
        np.testing.assert_allclose(np.asarray(back), a, atol=1e-15)
    with pytest.raises(ValueError, match="side"):
        cv.clinical_from_coordinates([0, 0, 0], "middle")


def test_axes_are_the_angular_velocity_map():
    q = np.array([0.3, -0.25, 0.15])
    J = np.asarray(cv.coordinate_axes(q))
    R = np.asarray(cv.rotation_from_coordinates(q))
    eps = 1e-7
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        dR = (np.asarray(cv.rotation_from_coordinates(q + dq))
              - np.asarray(cv.rotation_from_coordinates(q - dq))) / (2 * eps)
        W = dR @ R.T  # hat(omega)
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(omega, J[:, i], atol=1e-8)


def test_generalized_force_round_trip_and_power():
    q = np.array([-0.2, 0.3, 0.1])
    tau = np.array([1e-3, -2e-3, 0.5e-3])
    Q = np.asarray(cv.generalized_from_torque(tau, q))
    np.testing.assert_allclose(np.asarray(cv.torque_from_generalized(Q, q)), tau, atol=1e-18)
    qdot = np.array([0.4, -0.1, 0.7])
    omega = np.asarray(cv.coordinate_axes(q)) @ qdot
    assert np.dot(Q, qdot) == pytest.approx(np.dot(tau, omega), rel=1e-12)


def test_tissue_laws_agree_on_axes_and_differ_off_them():
    k1, k3 = 2.225e-3, 3.453e-3

    class P:
        orbital_k_linear, orbital_k_cubic = k1, k3

    for q in ([0.3, 0, 0], [0, -0.3, 0], [0, 0, 0.2]):
        R = cv.rotation_from_coordinates(q)
        np.testing.assert_allclose(np.asarray(cv.fick_orbital_torque(R, k1, k3)),
                                   np.asarray(orbital_torque(R, P)), atol=1e-15)
    R = cv.rotation_from_coordinates([-np.radians(20), np.radians(20), 0])
    diff = np.asarray(cv.fick_orbital_torque(R, k1, k3)) - np.asarray(orbital_torque(R, P))
    assert 0.1e-3 < np.linalg.norm(diff) < 0.2e-3  # N·m: ~0.14 N·mm, mostly torsion


def test_small_rotations_agree_to_first_order():
    w = np.array([1e-4, -2e-4, 0.5e-4])
    q = np.asarray(cv.coordinates_from_rotation(exp_so3(w)))
    np.testing.assert_allclose(q, [w[1], w[2], w[0]], atol=1e-7)


opensim = pytest.importorskip("opensim")


def test_opensim_body_rotation_and_axes_match():
    from pineye.interop.opensim import export_osim, load_opensim_model

    model, state = load_opensim_model(export_osim("urdf/emmetropic.urdf"))  # PathSprings
    q = [0.2, -0.15, 0.1]
    cs = model.getCoordinateSet()
    for i in range(3):
        cs.get(i).setValue(state, q[i], False)
        cs.get(i).setSpeedValue(state, [0.3, -0.2, 0.5][i])
    model.realizeVelocity(state)
    body = model.getBodySet().get(0)
    Rs = body.getTransformInGround(state).R()
    R = np.array([[Rs.get(i, j) for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(R, np.asarray(cv.rotation_from_coordinates(q)), atol=1e-14)
    w = body.getAngularVelocityInGround(state)
    omega = np.array([w.get(i) for i in range(3)])
    np.testing.assert_allclose(omega, np.asarray(cv.coordinate_axes(q)) @ [0.3, -0.2, 0.5],
                               atol=1e-14)
    assert [cs.get(i).getName() for i in range(3)] == list(cv.COORDINATES["right"])
