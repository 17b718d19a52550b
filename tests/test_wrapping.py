"""Wrapped paths on the sphere (pineye.model.wrapping): lengths, moment arms, wrap/unwrap."""

import numpy as np
import pytest

import pineye.model  # noqa: F401  (float64)
import jax
import jax.numpy as jnp

from pineye.model.rotations import exp_so3
from pineye.model.wrapping import sphere_path

R = 12e-3
PULLEY = jnp.array([-10.2e-3, 0.3e-3, 12.0e-3])  # UPAT LR pulley


def _insertion(angle_deg):
    """A point of the 12 mm sphere in the plane of the pulley and the x axis."""
    n = jnp.cross(jnp.array([1.0, 0, 0]), PULLEY)
    n = n / jnp.linalg.norm(n)
    return exp_so3(jnp.radians(angle_deg) * n) @ jnp.array([R, 0, 0])


def test_straight_when_clear_wrapped_when_cut_and_lengths_agree():
    # the pulley lies ~130 deg from the x axis, its tangent angle ~40 deg: wrap below ~90 deg
    clear, cut = sphere_path(PULLEY, _insertion(100.0)), sphere_path(PULLEY, _insertion(20.0))
    assert not bool(clear.wrapped) and float(clear.arc_of_contact) == 0.0
    assert float(clear.length) == pytest.approx(float(jnp.linalg.norm(PULLEY - _insertion(100.0))))
    assert bool(cut.wrapped) and float(cut.arc_of_contact) > 0
    # the straight chord through the globe is shorter than the wrapped path
    assert float(cut.length) > float(jnp.linalg.norm(PULLEY - _insertion(20.0)))
    # tangent point on the sphere, its tangent line perpendicular to the radius
    t = cut.leaving_point
    assert float(jnp.linalg.norm(t)) == pytest.approx(R, rel=1e-12)
    assert abs(float(jnp.dot(t, PULLEY - t))) < 1e-15


def test_continuous_and_c1_through_wrap_unwrap():
    p = float(jnp.linalg.norm(PULLEY))
    # the boundary: angle between insertion and pulley = arccos(r / p)
    e = PULLEY / p
    theta_p = float(jnp.degrees(jnp.arctan2(jnp.linalg.norm(jnp.cross(jnp.array([1.0, 0, 0]), e)), e[0])))
    edge = theta_p - float(np.degrees(np.arccos(R / p)))
    f = jax.jit(lambda a: sphere_path(PULLEY, _insertion(a)).length)
    g = jax.jit(jax.grad(lambda a: sphere_path(PULLEY, _insertion(a)).length))
    h = 1e-7
    # no jump: the step across the edge is the slope times the step
    assert abs(float(f(edge + h)) - float(f(edge - h)) - 2 * h * float(g(edge))) < 1e-16
    assert float(g(edge + h)) == pytest.approx(float(g(edge - h)), rel=1e-5)
    arm = jax.jit(lambda a: sphere_path(PULLEY, _insertion(a)).moment_arm)
    assert np.allclose(arm(edge + h), arm(edge - h), atol=1e-10)


@pytest.mark.parametrize("angle", [15.0, 60.0, 110.0])  # wrapped, wrapped, straight
def test_moment_arm_is_minus_the_length_derivative(angle):
    ins = _insertion(angle)
    length = jax.jit(lambda d: sphere_path(PULLEY, exp_so3(d) @ ins).length)
    fd = np.array([(float(length(h * k)) - float(length(-h * k))) / (2 * h)
                   for h in [1e-6] for k in np.eye(3)])
    arm = np.asarray(sphere_path(PULLEY, ins).moment_arm)
    assert np.allclose(-fd, arm, atol=1e-9)
    ad = np.asarray(jax.grad(length)(jnp.zeros(3)))
    assert np.allclose(-ad, arm, atol=1e-12)


def test_recession_within_the_arc_of_contact_leaves_the_moment_arm_unchanged():
    ins = _insertion(10.0)
    before = sphere_path(PULLEY, ins)
    arc = float(before.arc_of_contact)
    assert arc > 3e-3
    n = jnp.cross(ins, PULLEY)
    n = n / jnp.linalg.norm(n)
    for r_mm in (1.0, 2.0, 0.9 * arc * 1e3):
        moved = exp_so3(r_mm * 1e-3 / R * n) @ ins  # along the arc toward the pulley
        after = sphere_path(PULLEY, moved)
        assert np.allclose(after.moment_arm, before.moment_arm, atol=1e-15)
        assert float(after.length) == pytest.approx(float(before.length) - r_mm * 1e-3, abs=1e-15)
    # beyond the tangent point the muscle leaves at the insertion: the arm changes
    past = sphere_path(PULLEY, exp_so3(1.2 * arc / R * n) @ ins)
    assert not bool(past.wrapped)
    assert not np.allclose(past.moment_arm, before.moment_arm, atol=1e-6)


def test_arc_of_contact_of_the_shipped_recti():
    from pineye.clinical.describe import arcs_of_contact_mm
    from pineye.surgery.arguments import resolve_patient

    arcs = arcs_of_contact_mm(resolve_patient(None).patient)
    assert set(arcs) == {"LR", "MR", "SR", "IR"}
    assert all(v >= 0 for v in arcs.values())
    assert 5.0 < arcs["LR"] < 9.0  # UPAT pulleys: ~6.9 mm (Kushner 1991: 9.5-14.4 mm)
