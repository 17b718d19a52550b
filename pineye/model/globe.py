r"""Globe geometry: an ellipsoid (a sphere in the healthy baseline) centred at c.

The globe frame's origin is the centre of rotation (the spherical joint); the globe's
geometric centre c (``Patient.globe_centre``, m) is at the origin unless the patient states an
offset (a measured rotation centre, :mod:`pineye.model.variants`). Semi-axes
``(axial, vertical, horizontal)`` in metres lie along the globe frame's x, y, z.
A point p is on the sclera when :math:`\rho(p) = \sqrt{\sum_i ((p_i - c_i) / a_i)^2} = 1`.
Every helper takes ``centre`` (c, (3,) m; ``None`` = the origin, the results then being
exactly those of a globe centred on its joint); "radial" means along the ray from c.

Recession: an insertion is moved back along the sclera in the plane that
holds the globe's geometric centre c, the insertion and the muscle's line of action (the pulley). In that
plane the sclera is the curve

.. math:: c(\varphi) = d(\varphi) / \rho(d(\varphi)), \qquad
          d(\varphi) = \cos\varphi\, u + \sin\varphi\, v,

with u the insertion's direction from c and v the in-plane unit vector toward the pulley. The
recession by an arc length s (m) is :math:`c(\varphi^*)` with
:math:`\int_0^{\varphi^*} |c'(\varphi)| d\varphi = s`; on a sphere of radius r this is a
great-circle arc, :math:`\varphi^* = s / r`. The caliper reads the chord
:math:`|c(\varphi^*) - c(0)|`. With an offset centre every point is taken relative to c and
put back (the section curve is c + c(phi)); arcs and chords do not depend on c.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..arrays import device_array

# Gauss-Legendre nodes on [0, 1] for the arc-length integral: the integrand |c'| is smooth
# and, for any physiological globe (axis ratio < 1.5), 24 nodes give round-off accuracy.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_GL_X = device_array(0.5 * (_GL_X + 1.0))
_GL_W = device_array(0.5 * _GL_W)

# Newton iterations for the arc-length inverse: quadratic convergence from the spherical
# guess phi = s / |p|; six iterations reach round-off for recessions up to a quarter turn.
_ARC_NEWTON_STEPS = 6


def _rel(p, centre):
    """p relative to the geometric centre (p itself, unchanged, when ``centre`` is None)."""
    return p if centre is None else p - centre


def _abs(q, centre):
    """A centre-relative point back in the globe frame."""
    return q if centre is None else q + centre


def namespace(*arrays):
    """The array module for these arguments: numpy when none is a JAX array (a host check of
    a patient file, a generated variant: each operation stays in numpy instead of dispatching
    one small XLA program per operation, which a fresh process would compile or read from
    its cache one by one), jax.numpy otherwise (a pytree's leaves, a tracer under jit)."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def surface_ratio(semi_axes, p, centre=None):
    """rho(p) = sqrt(sum ((p_i - c_i)/a_i)^2): 1 on the sclera, > 1 outside (dimensionless)."""
    xp = namespace(semi_axes, p, centre)
    return xp.sqrt(xp.sum((_rel(xp.asarray(p), centre) / xp.asarray(semi_axes)) ** 2, axis=-1))


def project_radially(semi_axes, p, centre=None):
    """The point of the sclera on the ray from the geometric centre through p."""
    xp = namespace(semi_axes, p, centre)
    q = _rel(xp.asarray(p), centre)
    with np.errstate(divide="ignore", invalid="ignore"):  # p at c: NaN, as in JAX
        return _abs(q / surface_ratio(semi_axes, q)[..., None], centre)


def radial_distance_to_surface(semi_axes, p, centre=None):
    """Signed distance (m) from the sclera to p along the ray from the geometric centre
    (> 0 outside)."""
    xp = namespace(semi_axes, p, centre)
    q = _rel(xp.asarray(p), centre)
    rho = surface_ratio(semi_axes, q)
    with np.errstate(divide="ignore", invalid="ignore"):  # p at c: NaN, as in JAX
        return xp.linalg.norm(q, axis=-1) * (1.0 - 1.0 / rho)


def outward_normal(semi_axes, p, centre=None):
    """Unit outward normal of the ellipsoid at the surface point p."""
    n = _rel(p, centre) / semi_axes**2
    return n / jnp.linalg.norm(n)


def _plane_basis(insertion, toward):
    u = insertion / jnp.linalg.norm(insertion)
    v = toward - jnp.dot(toward, u) * u
    return u, v / jnp.linalg.norm(v)


def _curve(semi_axes, u, v, phi):
    d = jnp.cos(phi) * u + jnp.sin(phi) * v
    return d / surface_ratio(semi_axes, d)


def _speed(semi_axes, u, v, phi):
    """|c'(phi)| (m/rad) of the plane section of the sclera."""
    d = jnp.cos(phi) * u + jnp.sin(phi) * v
    dd = -jnp.sin(phi) * u + jnp.cos(phi) * v
    rho = surface_ratio(semi_axes, d)
    drho = jnp.sum(d * dd / semi_axes**2) / rho
    dc = dd / rho - d * drho / rho**2
    return jnp.linalg.norm(dc)


def arc_length(semi_axes, u, v, phi):
    """Arc length (m) of the plane section from angle 0 to phi (Gauss-Legendre)."""
    speeds = jax.vmap(lambda t: _speed(semi_axes, u, v, t * phi))(_GL_X)
    return phi * jnp.dot(_GL_W, speeds)


def plane_section(insertion, toward, centre=None):
    """Orthonormal (u, v) of the plane through the geometric centre, the insertion and
    ``toward``: u along the insertion (from the centre), v in-plane toward ``toward`` (the
    muscle's pulley)."""
    return _plane_basis(_rel(insertion, centre), _rel(toward, centre))


def point_on_section(semi_axes, u, v, phi, centre=None):
    """The sclera point (m, globe frame) of the plane section at angle phi (rad) from u."""
    return _abs(_curve(semi_axes, u, v, phi), centre)


def angle_for_arc(semi_axes, u, v, arc_m, radius_m):
    """The section angle phi (rad) whose arc from u is arc_m (m); Newton from arc/radius
    (``radius_m``: the insertion's distance from the geometric centre, the first guess only)."""

    def newton(_, phi):
        return phi - (arc_length(semi_axes, u, v, phi) - arc_m) / _speed(semi_axes, u, v, phi)

    return jax.lax.fori_loop(0, _ARC_NEWTON_STEPS, newton, arc_m / radius_m)


# Nodes for the arc between two neighbouring angles of :func:`angles_for_arcs` (a few
# hundredths of a rad: 8 nodes integrate the smooth speed to round-off).
_GL8_X, _GL8_W = np.polynomial.legendre.leggauss(8)
_GL8_X = device_array(0.5 * (_GL8_X + 1.0))
_GL8_W = device_array(0.5 * _GL8_W)
_PATH_NEWTON_STEPS = 2


def angles_for_arcs(semi_axes, u, v, arcs_m):
    r"""The section angles (k,) of ascending arcs ``arcs_m`` (k,; m, from 0): the inverse of
    :func:`arc_length` along a path, each angle from the previous one — the predictor
    :math:`\varphi_{j} + \Delta s / |c'(\varphi_j)|`, then Newton on the arc *increment*
    :math:`\int_{\varphi_j}^{\varphi} |c'|` (8-node Gauss-Legendre on the short interval),
    ``_PATH_NEWTON_STEPS`` times. The same angles as :func:`angle_for_arc` (to round-off)
    for a fraction of its work: what a sweep over a dose grid needs."""

    def increment(phi0, phi):
        t = phi0 + _GL8_X * (phi - phi0)
        return (phi - phi0) * jnp.dot(_GL8_W, jax.vmap(lambda x: _speed(semi_axes, u, v, x))(t))

    def step(carry, arc):
        phi0, arc0 = carry
        ds = arc - arc0
        phi = phi0 + ds / _speed(semi_axes, u, v, phi0)
        for _ in range(_PATH_NEWTON_STEPS):
            phi = phi - (increment(phi0, phi) - ds) / _speed(semi_axes, u, v, phi)
        return (phi, arc), phi

    start = (jnp.zeros_like(arcs_m[0]), jnp.zeros_like(arcs_m[0]))
    return jax.lax.scan(step, start, arcs_m)[1]


def recess_along_sclera(semi_axes, insertion, toward, arc_m, centre=None):
    """Move a surface point by an arc length arc_m (m) toward ``toward`` along the sclera.

    ``toward`` is any point of the plane (with the geometric centre and the insertion) in
    which the arc runs: the muscle's pulley for a recession. Negative arc_m moves it forward
    (an advancement). Returns the new point (m, globe frame), on the sclera.
    """
    u, v = plane_section(insertion, toward, centre)
    phi = angle_for_arc(semi_axes, u, v, arc_m, jnp.linalg.norm(_rel(insertion, centre)))
    return point_on_section(semi_axes, u, v, phi, centre)


def chord_of_recession(semi_axes, insertion, toward, arc_m, centre=None):
    """Straight-line distance (m) between the insertion and its recessed position."""
    return jnp.linalg.norm(recess_along_sclera(semi_axes, insertion, toward, arc_m, centre)
                           - insertion)


def arc_between(semi_axes, insertion, toward, point, centre=None):
    """Arc length (m) along the plane section from ``insertion`` to ``point`` (in that plane)."""
    u, v = plane_section(insertion, toward, centre)
    q = _rel(point, centre)
    phi = jnp.arctan2(jnp.dot(q, v), jnp.dot(q, u))
    return arc_length(semi_axes, u, v, phi)
