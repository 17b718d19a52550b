"""Globe geometry: sclera arcs and chords against closed forms and independent integration."""

import math

import pineye.model  # noqa: F401  (switches JAX to float64 before any array exists)
import jax
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from pineye.model import globe

arc_length = jax.jit(globe.arc_length)
recess = jax.jit(globe.recess_along_sclera)
chord = jax.jit(globe.chord_of_recession)
arc_between = jax.jit(globe.arc_between)
project = jax.jit(globe.project_radially)
ratio = jax.jit(globe.surface_ratio)

MM = 1e-3
unit_vectors = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(
    lambda v: np.linalg.norm(v) > 0.2).map(lambda v: v / np.linalg.norm(v))
# Physiological globes (axis ratio < 1.5, where globe.py promises round-off accuracy).
semi_axes = st.tuples(*[st.floats(10.0, 14.5)] * 3).map(lambda t: np.array(t) * MM)


def plane_basis(insertion, toward):
    """Orthonormal (u, v) of the plane through the centre, the insertion and toward."""
    u = insertion / np.linalg.norm(insertion)
    v = toward - np.dot(toward, u) * u
    return u, v / np.linalg.norm(v)


def speed_polar(semi, u, v, phi):
    """|c'(phi)| of the plane section, written independently in polar form:
    r(phi) = Q^(-1/2), Q = sum d_i^2 / a_i^2, speed = sqrt(r^2 + r'^2)."""
    d = math.cos(phi) * u + math.sin(phi) * v
    dd = -math.sin(phi) * u + math.cos(phi) * v
    q = float(np.sum(d * d / semi**2))
    dq = float(2.0 * np.sum(d * dd / semi**2))
    r = q**-0.5
    dr = -0.5 * q**-1.5 * dq
    return math.hypot(r, dr)


def arc_quad(semi, u, v, phi):
    value, _ = quad(lambda t: speed_polar(semi, u, v, t), 0.0, phi, epsabs=1e-16, epsrel=1e-13,
                    limit=200)
    return value


def in_plane_angle(u, v, p):
    return math.atan2(float(np.dot(p, v)), float(np.dot(p, u)))


def non_parallel(a, b):
    return abs(float(np.dot(a, b))) < 0.95


# ----------------------------------------------------------------------------- sphere


@settings(deadline=None, max_examples=40)
@given(r_mm=st.floats(8.0, 16.0), u=unit_vectors, t=unit_vectors,
       angle=st.floats(-math.pi / 2, math.pi / 2))
def test_arc_on_sphere_is_radius_times_angle(r_mm, u, t, angle):
    assume(non_parallel(u, t))
    r = r_mm * MM
    semi = np.full(3, r)
    uu, vv = plane_basis(u, t)
    assert float(arc_length(semi, uu, vv, angle)) == pytest.approx(r * angle, rel=1e-13, abs=1e-18)


@settings(deadline=None, max_examples=40)
@given(r_mm=st.floats(8.0, 16.0), u=unit_vectors, t=unit_vectors, arc_mm=st.floats(-15.0, 15.0))
def test_recession_on_sphere_is_a_great_circle_arc(r_mm, u, t, arc_mm):
    assume(non_parallel(u, t))
    r = r_mm * MM
    semi = np.full(3, r)
    p = r * u
    q = np.asarray(recess(semi, p, t, arc_mm * MM))
    angle = arc_mm * MM / r
    uu, vv = plane_basis(p, t)
    expected = r * (math.cos(angle) * uu + math.sin(angle) * vv)
    np.testing.assert_allclose(q, expected, atol=1e-15)
    assert float(chord(semi, p, t, arc_mm * MM)) == pytest.approx(
        2 * r * abs(math.sin(angle / 2)), rel=1e-12, abs=1e-17)


# ----------------------------------------------------------------------------- ellipsoid


@settings(deadline=None, max_examples=40)
@given(semi=semi_axes, u=unit_vectors, t=unit_vectors, phi=st.floats(-1.6, 1.6))
def test_arc_length_on_ellipsoid_matches_quadrature(semi, u, t, phi):
    assume(non_parallel(u, t))
    uu, vv = plane_basis(u, t)
    assert float(arc_length(semi, uu, vv, phi)) == pytest.approx(
        arc_quad(semi, uu, vv, phi), rel=1e-11, abs=1e-16)


def test_arc_length_on_ellipsoid_matches_dense_polyline():
    semi = np.array([13.575, 12.855, 12.45]) * MM  # the -9 D globe
    uu, vv = plane_basis(np.array([0.6, 0.1, 0.8]), np.array([-0.7, 0.3, 0.4]))
    phi = 1.2
    ts = np.linspace(0.0, phi, 200_001)
    d = np.cos(ts)[:, None] * uu + np.sin(ts)[:, None] * vv
    c = d / np.sqrt(np.sum((d / semi) ** 2, axis=1))[:, None]
    polyline = np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1))
    # A polyline under-reads by ~ L (h kappa)^2 / 24: ~1e-13 relative at this density.
    assert float(arc_length(semi, uu, vv, phi)) == pytest.approx(polyline, rel=1e-10)


@settings(deadline=None, max_examples=40)
@given(semi=semi_axes, u=unit_vectors, t=unit_vectors, arc_mm=st.floats(-15.0, 15.0))
@example(semi=np.array([0.01235886, 0.0145, 0.01]), u=np.array([0.70211823, 0.71206039, 0.0]),
         t=np.array([0.0, 0.0, 1.0]), arc_mm=0.0)  # found by hypothesis: chord 1e-18 m at zero
def test_recession_on_ellipsoid_moves_by_the_requested_arc(semi, u, t, arc_mm):
    assume(non_parallel(u, t))
    p = np.asarray(project(semi, u))
    s = arc_mm * MM
    q = np.asarray(recess(semi, p, t, s))
    # on the sclera, in the plane of the centre, the insertion and `toward`
    assert abs(float(ratio(semi, q)) - 1.0) < 1e-12
    normal = np.cross(p, t)
    assert abs(np.dot(q, normal)) / (np.linalg.norm(q) * np.linalg.norm(normal)) < 1e-12
    # the arc from p to q, integrated independently, is the requested one
    uu, vv = plane_basis(p, t)
    assert arc_quad(semi, uu, vv, in_plane_angle(uu, vv, q)) == pytest.approx(s, rel=1e-10, abs=1e-14)
    assert float(arc_between(semi, p, t, q)) == pytest.approx(s, rel=1e-10, abs=1e-14)
    # moving toward `toward` for a positive arc
    if s > 1e-6:
        assert in_plane_angle(uu, vv, q) > 0
    # chord: what the caliper reads, never longer than the arc. |q - p| of two ~12 mm
    # vectors cannot resolve below a few ulps of |p| (~1e-17 m): a recession of 1e-18 m gave
    # chord 1.01e-18 against q - p = 0
    c = float(chord(semi, p, t, s))
    assert c == pytest.approx(np.linalg.norm(q - p), rel=1e-12,
                              abs=8 * np.finfo(float).eps * np.linalg.norm(p))
    assert c <= abs(s) * (1 + 1e-12) + 1e-16  # round-off of a zero recession


def test_chord_is_shorter_than_arc_for_the_clinical_range():
    semi = np.array([13.575, 12.855, 12.45]) * MM
    p = np.asarray(project(semi, np.array([6.5, 0.0, 10.1])))  # LR insertion, -9 D globe
    toward = np.array([-10.2, 0.3, 12.0]) * MM  # LR pulley
    for arc_mm in np.arange(0.5, 12.5, 0.5):
        c = float(chord(semi, p, toward, arc_mm * MM))
        assert 0.0 < c < arc_mm * MM
    assert float(chord(semi, p, toward, 0.0)) < 1e-16  # zero, to round-off


# ----------------------------------------------------------------------------- surface


@settings(deadline=None, max_examples=40)
@given(semi=semi_axes, d=unit_vectors, scale=st.floats(0.5, 2.0))
def test_radial_projection_lands_on_the_sclera(semi, d, scale):
    p = np.asarray(project(semi, d * scale * 12 * MM))
    assert abs(float(ratio(semi, p)) - 1.0) < 1e-14
    np.testing.assert_allclose(p / np.linalg.norm(p), d, atol=1e-14)
    dist = float(globe.radial_distance_to_surface(semi, d * scale * 12 * MM))
    assert dist == pytest.approx(scale * 12 * MM - np.linalg.norm(p), abs=1e-15)
