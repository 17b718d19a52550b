r"""Muscle paths that wrap the globe: pulley -> tangent point -> geodesic arc -> insertion.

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

**The ellipsoid** (:func:`ellipsoid_path`, what the plant uses; it reduces to the closed
form above on a sphere, tested). The wrapping surface is the globe's ellipsoid (semi-axes a,
centred at the globe centre C) scaled about C so that it passes through the insertion
(:math:`a' = \rho(I - C)\,a`; :math:`\rho = 1` for an insertion on the sclera). The shortest
path from P to I that does not enter it is a geodesic of the surface from I to a leaving point
T and the straight segment T -> P, tangent to the surface at T and continuing the geodesic's
direction there. It is solved as a curve between I and T (points relative to C):

.. math:: c(t) = d(t) / \rho(d(t)), \qquad
          d(t) = \cos(\varphi t)\,u + \sin(\varphi t)\,v
                 + \varphi\Big(\omega t + \sum_{k=1}^{K} b_k\, t(1 - t) P_{k-1}(2t - 1)\Big)\,n,
          \quad t \in [0, 1],

u along I - C, v in the plane of C, I, P toward P, :math:`n = u \times v` (so c(0) = I, and
c(1) = T), :math:`P_k` Legendre polynomials. The unknowns are the end's in-plane angle
:math:`\varphi` and out-of-plane offset :math:`\omega` (where T is) and the shape b; the
:math:`K + 2` equations are that the curve is a geodesic (its geodesic curvature
:math:`c'' \cdot (N \times c')/|c'|^3` vanishes at the K Gauss-Legendre nodes of [0, 1],
N the surface normal: collocation) and that P lies on its tangent line at T
(:math:`e \cdot N_T = 0` and :math:`e \cdot (N_T \times \hat c'(1)) = 0`, e the unit T -> P).
c, c' and c'' are in closed form (d(t) and its derivatives, then the quotient rule). Newton
on them (``_NEWTON_STEPS``, Jacobian by forward-mode AD) starts from the plane section
(b = 0, :math:`\omega = 0`, :math:`\varphi` the section's tangent angle in closed form: with
the section :math:`x^T M x = 1`, :math:`M = B^T \mathrm{diag}(a'^{-2}) B`, B = [u v], and
:math:`M = L L^T`, :math:`y = L^T x` maps it onto the unit circle, where the tangent point
from :math:`L^T p` lies at :math:`\arccos(1/|L^T p|)` from it). The solution is
differentiated implicitly (a ``custom_jvp``: :math:`\dot z = -(\partial_z F)^{-1}\dot F`, the
rule written with the solve itself, so that it differentiates again): no loop is
differentiated and JAX's derivatives of the path are those of the discrete geodesic. The
curve's length :math:`s = \int_0^1 |c'(t)|\,dt` is by 24-node Gauss-Legendre. Then

.. math:: L = s + |P - T|,

and |P - I| when the straight segment clears the surface (the section's tangent angle
:math:`\le 0`: the segment P-I lies in the plane of the section, so it cuts the ellipsoid
exactly when it cuts the section). At the edge T = I and s = 0 from both sides: L and
:math:`\partial L/\partial P = e` are continuous (C1). On a sphere the plane section is the
great circle: the start solves the equations and the closed form is reproduced to round-off.
With K = 6 the path agrees with an independent geodesic-shooting solver to ~1e-13 in
length and ~1e-10 in moment arm (:mod:`pineye.interop.geodesic`; ``benchmarks/wrap_ellipsoid.py``)
over the +-35 deg field: the tension at T along e then does the virtual work of the length,
:math:`T \times e = -\partial L/\partial\delta` (tested). A recession moves the insertion
along the plane section (:mod:`pineye.model.globe`), which on an ellipsoid is not the
geodesic: T then moves by a little (measured in the tests).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .globe import plane_section, surface_ratio
from ..arrays import device_array

# The geodesic's shape functions (K, module docstring): the moment arm converges
# spectrally, ~1e-10 relative at K = 6 (collocation) against geodesic shooting.
_SHAPES = 6
# Newton steps from the plane section: four reach round-off over the +-35 deg field.
_NEWTON_STEPS = 4


def _legendre_nodes(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _shape_table(t):
    """The shape functions t(1 - t) P_k(2t - 1), k = 0..K-1, and their first two
    derivatives at the nodes t: three (len(t), K) arrays (numpy, constants of the program)."""
    rows = []
    for k in range(_SHAPES):
        legendre = np.polynomial.Legendre.basis(k, domain=[0.0, 1.0]).convert(
            kind=np.polynomial.Polynomial)
        s = np.polynomial.Polynomial([0.0, 1.0, -1.0]) * legendre
        rows.append([s(t), s.deriv(1)(t), s.deriv(2)(t)])
    return tuple(device_array(np.array([r[j] for r in rows]).T) for j in range(3))


# Gauss-Legendre nodes on [0, 1]: 24 for the curve's length (a smooth integrand over at most
# a quarter turn or so: round-off), K for the geodesic equation (collocation).
_ARC_T, _ARC_W = _legendre_nodes(24)
_ARC_SHAPE = _shape_table(_ARC_T)
_COL_T, _ = _legendre_nodes(_SHAPES)
_COL_SHAPE = _shape_table(_COL_T)
_END_SHAPE = _shape_table(np.array([1.0]))
_ARC_T, _ARC_W, _COL_T = (device_array(x) for x in (_ARC_T, _ARC_W, _COL_T))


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


def _section_tangent_angle(p3, u, v, semi):
    """The plane section's tangent angle from u (rad) for the centre-relative pulley p3: > 0
    when the straight segment cuts the ellipsoid ``semi`` (closed form, module docstring)."""
    bu, bv = u / semi, v / semi
    l11 = jnp.linalg.norm(bu)
    l21 = jnp.dot(bu, bv) / l11
    l22 = jnp.sqrt(jnp.maximum(jnp.dot(bv, bv) - l21 * l21, 0.0))
    p1, p2 = jnp.dot(p3, u), jnp.dot(p3, v)
    q1, q2 = l11 * p1 + l21 * p2, l22 * p2
    qn = jnp.sqrt(q1 * q1 + q2 * q2)
    e1, e2 = q1 / qn, q2 / qn
    c = 1.0 / qn
    s = jnp.sqrt(jnp.maximum(1.0 - c * c, 0.0))
    # the tangent point on the insertion's side (L^T keeps orientation; I is clockwise of p)
    y1, y2 = c * e1 + s * e2, c * e2 - s * e1
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    return jnp.arctan2(x2, x1)


def _curve(z, t, table, frame, semi):
    r"""c, c', c'' (each (n, 3), centre-relative; per unit t) at the nodes t (n,) with their
    shape ``table``, for z = (phi, omega, b_1..b_K) (module docstring): d(t) and its
    derivatives in closed form, then :math:`c = d/\rho(d)` by the quotient rule."""
    u, v, n = frame
    phi = z[0]
    s, ds, dds = table
    h = z[1] * t + s @ z[2:]
    dh = z[1] + ds @ z[2:]
    ddh = dds @ z[2:]
    cos, sin = jnp.cos(phi * t)[:, None], jnp.sin(phi * t)[:, None]
    radial = cos * u + sin * v
    d = radial + (phi * h)[:, None] * n
    d1 = phi * (cos * v - sin * u) + (phi * dh)[:, None] * n
    d2 = -phi**2 * radial + (phi * ddh)[:, None] * n
    a = 1.0 / semi**2
    rho = jnp.sqrt(jnp.sum(d * d * a, axis=1))[:, None]
    r1 = jnp.sum(d * d1 * a, axis=1)[:, None] / rho
    r2 = (jnp.sum((d1 * d1 + d * d2) * a, axis=1)[:, None] - r1**2) / rho
    c = d / rho
    c1 = d1 / rho - d * r1 / rho**2
    c2 = d2 / rho - 2.0 * d1 * r1 / rho**2 - d * r2 / rho**2 + 2.0 * d * r1**2 / rho**3
    return c, c1, c2


def _unit(x):
    return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


def _conditions(z, p3, frame, semi, radius):
    r"""The K + 2 equations of the wrapped path (dimensionless): P on the tangent line at T
    (two), and the geodesic equation at the K collocation nodes (the geodesic curvature
    :math:`c'' \cdot (N \times c')/|c'|^3` times the radius, zero)."""
    c, c1, c2 = _curve(z, _COL_T, _COL_SHAPE, frame, semi)
    normal = _unit(c / semi**2)
    kappa = radius * jnp.sum(c2 * jnp.cross(normal, c1), axis=1) / jnp.linalg.norm(
        c1, axis=1)**3
    end, tangent, _ = (x[0] for x in _curve(z, jnp.ones(1), _END_SHAPE, frame, semi))
    normal = _unit(end / semi**2)
    e = _unit(p3 - end)
    return jnp.concatenate([jnp.stack([jnp.dot(e, normal),
                                       jnp.dot(e, jnp.cross(normal, _unit(tangent)))]),
                            kappa])


@jax.custom_jvp
def _solve(z0, p3, frame, semi, radius):
    """The root z of :func:`_conditions` by Newton from z0; differentiated implicitly."""
    def step(_, z):
        jac = jax.jacfwd(_conditions)(z, p3, frame, semi, radius)
        return z - jnp.linalg.solve(jac, _conditions(z, p3, frame, semi, radius))

    return jax.lax.fori_loop(0, _NEWTON_STEPS, step, z0)


@_solve.defjvp
def _solve_jvp(primals, tangents):
    r"""Implicit function theorem: :math:`\dot z = -(\partial_z F)^{-1} \dot F|_z`; written
    with :func:`_solve` itself, so that it differentiates again (higher orders)."""
    z0, *theta = primals
    z = _solve(z0, *theta)
    jac = jax.jacfwd(_conditions)(z, *theta)
    _, f_dot = jax.jvp(lambda *th: _conditions(z, *th), tuple(theta), tuple(tangents[1:]))
    return z, -jnp.linalg.solve(jac, f_dot)


@jax.jit
def ellipsoid_path(pulley, insertion, centre, semi_axes) -> WrappedPath:
    """The shortest path from ``pulley`` to ``insertion`` outside the ellipsoid ``semi_axes``
    (m) centred at ``centre`` and scaled through the insertion: a geodesic on it from the
    insertion to the leaving point, then straight (module docstring).

    All points (3,) in m in one frame (the globe frame: the ellipsoid's axes along x, y, z);
    ``leaving_point`` and ``moment_arm`` are about that frame's origin (the joint). Jitted:
    called outside a compiled function (the oracle's plant, eagerly) its Newton loop is
    compiled once per shape, not at every call."""
    p3 = pulley - centre
    i3 = insertion - centre
    semi = semi_axes * surface_ratio(semi_axes, i3)  # the ellipsoid through the insertion
    radius = jnp.linalg.norm(i3)
    u, v = plane_section(i3, p3)
    wrapped = _section_tangent_angle(p3, u, v, semi) > 0
    # where the segment clears the surface the wrapped branch is not used: it is solved for a
    # pulley that wraps (in the same plane) so that neither it nor its derivatives are NaN
    p_solve = jnp.where(wrapped, p3, 2.0 * radius * v - i3)
    frame = (u, v, jnp.cross(u, v))
    z0 = jnp.concatenate([_section_tangent_angle(p_solve, u, v, semi)[None],
                          jnp.zeros(_SHAPES + 1)])
    z = _solve(jax.lax.stop_gradient(z0), p_solve, frame, semi, radius)
    c, c1, _ = _curve(z, _ARC_T, _ARC_SHAPE, frame, semi)
    end = _curve(z, jnp.ones(1), _END_SHAPE, frame, semi)[0][0]
    arc = jnp.where(wrapped, jnp.dot(_ARC_W, jnp.linalg.norm(c1, axis=1)), 0.0)
    leave = jnp.where(wrapped, centre + end, insertion)
    d = pulley - leave
    free = jnp.linalg.norm(d)
    length = jnp.where(wrapped, free + arc, jnp.linalg.norm(pulley - insertion))
    arm = jnp.cross(leave, d / free)
    return WrappedPath(length, arc, leave, arm, wrapped)
