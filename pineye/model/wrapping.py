r"""Muscle paths that wrap the globe: pulley -> tangent point -> great-circle arc -> insertion.

Closed form on the sphere through the insertion (centre O, radius :math:`r = |I|`), in the
plane of O, the pulley P and the insertion I. With :math:`p = |P|`,
:math:`\beta = \angle IOP` and the tangent angle :math:`\alpha = \arccos(r/p)`
(:math:`\angle TOP` for the tangent point T of the line from P), the straight segment P-I
would cut the globe exactly when :math:`\beta > \alpha`; the muscle then leaves the sclera at
T and lies on it over the arc of contact :math:`r(\beta - \alpha)`:

.. math:: L = \begin{cases} |P - I| & \beta \le \alpha \\
          \sqrt{p^2 - r^2} + r(\beta - \alpha) & \beta > \alpha \end{cases}

Both branches meet with equal value and equal derivative at :math:`\beta = \alpha`
(:math:`dL/d\beta = r` on either side), so L is C1 through wrap/unwrap. The tension acts on
the globe where the muscle leaves it: the moment arm (torque per newton, about O) is
:math:`X \times (P - X)/|P - X|` with X = I unwrapped and X = T wrapped; it equals
:math:`-\partial L/\partial\delta` for a rotation :math:`\delta` of the insertion (tested
against finite differences). A recession that stays within the arc of contact moves I along
the arc toward T: T, hence the moment arm, is unchanged and L shortens by the arc moved.

**The ellipsoid** (:func:`section_path`, what the plant uses; it reduces to the closed form
above on a sphere, tested). The wrapping surface is the globe's ellipsoid (semi-axes a,
centred at the globe centre C) scaled about C so that it passes through the insertion
(:math:`a' = \rho(I - C)\,a`; :math:`\rho = 1` for an insertion on the sclera). The path
lies in the plane of C, P and I (the plane a recession moves the insertion in,
:mod:`pineye.model.globe`), on the ellipse that plane cuts from the ellipsoid. With in-plane
coordinates x (orthonormal u along I - C, v toward P) the ellipse is
:math:`x^T M x = 1`, :math:`M = B^T \mathrm{diag}(a'^{-2}) B`, B = [u v]. The tangent points
from the pulley's in-plane point p follow in closed form from the circle's: with
:math:`M = L L^T` (Cholesky), :math:`y = L^T x` maps the ellipse onto the unit circle and
keeps tangency and orientation, and from :math:`p' = L^T p` the tangent points lie at
:math:`\pm\arccos(1/|p'|)` from the direction of p'; the muscle leaves at the one on the
insertion's side, :math:`T = L^{-T} y_T` (angle :math:`\varphi_T` from u). It wraps when :math:`\varphi_T > 0` (T between I and P: the
straight segment would cut the ellipse); then

.. math:: L = |P - T| + s(0, \varphi_T),

s the arc length of the section (:func:`pineye.model.globe.arc_length`, Gauss-Legendre), and
|P - I| otherwise. At :math:`\varphi_T = 0` T = I and both branches have
:math:`dL/ds = -1` along the section: C1. The tension acts at T along (P - T)/|P - T|, a
tangent of the ellipsoid. The plane section is not a geodesic of an ellipsoid (it is on a
sphere); ``benchmarks/wrap_ellipsoid.py`` measures its error against a numerical geodesic.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .globe import arc_length, plane_section, surface_ratio


class WrappedPath(NamedTuple):
    length: jax.Array  # m
    arc_of_contact: jax.Array  # m (0 when the straight segment clears the globe)
    leaving_point: jax.Array  # (3,) where the muscle leaves the globe: T wrapped, I straight
    moment_arm: jax.Array  # (3,) torque about the centre per newton of tension (m)
    wrapped: jax.Array  # bool


def sphere_path(pulley, insertion) -> WrappedPath:
    """The wrapped path from ``pulley`` to ``insertion`` (both (3,), m, globe-centred)."""
    r = jnp.linalg.norm(insertion)
    p = jnp.linalg.norm(pulley)
    e = pulley / p
    normal = jnp.cross(insertion, pulley)
    s = jnp.linalg.norm(normal)
    n = normal / jnp.where(s > 0, s, 1.0)
    beta = jnp.arctan2(s, jnp.dot(insertion, pulley))
    free = jnp.sqrt(jnp.maximum(p * p - r * r, 0.0))
    alpha = jnp.arctan2(free, r)
    w = jnp.cross(e, n)  # in the plane, perpendicular to e, toward the insertion
    tangent = r * (jnp.cos(alpha) * e + jnp.sin(alpha) * w)
    wrapped = beta > alpha
    arc = jnp.where(wrapped, r * (beta - alpha), 0.0)
    straight = jnp.linalg.norm(pulley - insertion)
    length = jnp.where(wrapped, free + arc, straight)
    x = jnp.where(wrapped, tangent, insertion)
    d = pulley - x
    arm = jnp.cross(x, d / jnp.linalg.norm(d))
    return WrappedPath(length, arc, x, arm, wrapped)


def section_path(pulley, insertion, centre, semi_axes) -> WrappedPath:
    """The wrapped path on the ellipsoid ``semi_axes`` (m) centred at ``centre`` and scaled
    through the insertion, in the plane of centre, pulley and insertion (module docstring).

    All points (3,) in m in one frame (the globe frame: the ellipsoid's axes along x, y, z);
    ``leaving_point`` and ``moment_arm`` are about that frame's origin (the joint)."""
    p3 = pulley - centre
    i3 = insertion - centre
    semi = semi_axes * surface_ratio(semi_axes, i3)  # the ellipsoid through the insertion
    u, v = plane_section(i3, p3)
    bu, bv = u / semi, v / semi
    # the section x^T M x = 1, M = L L^T (Cholesky): y = L^T x maps it onto the unit circle,
    # where the tangent point from p' = L^T p is at angle arccos(1/|p'|) from p' (on the
    # insertion's side: L^T keeps orientation, and the insertion is clockwise of p)
    l11 = jnp.linalg.norm(bu)
    l21 = jnp.dot(bu, bv) / l11
    l22 = jnp.sqrt(jnp.maximum(jnp.dot(bv, bv) - l21 * l21, 0.0))
    p1, p2 = jnp.dot(p3, u), jnp.dot(p3, v)
    q1, q2 = l11 * p1 + l21 * p2, l22 * p2
    qn = jnp.sqrt(q1 * q1 + q2 * q2)
    e1, e2 = q1 / qn, q2 / qn
    c = 1.0 / qn
    s = jnp.sqrt(jnp.maximum(1.0 - c * c, 0.0))
    y1, y2 = c * e1 + s * e2, c * e2 - s * e1
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    phi = jnp.arctan2(x2, x1)
    wrapped = phi > 0
    tangent = centre + x1 * u + x2 * v
    arc = jnp.where(wrapped, arc_length(semi, u, v, jnp.where(wrapped, phi, 0.0)), 0.0)
    leave = jnp.where(wrapped, tangent, insertion)
    d = pulley - leave
    free = jnp.linalg.norm(d)
    length = jnp.where(wrapped, free + arc, jnp.linalg.norm(pulley - insertion))
    arm = jnp.cross(leave, d / free)
    return WrappedPath(length, arc, leave, arm, wrapped)
