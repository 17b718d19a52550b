r"""A numerical wrapped path on the ellipsoid: an independent reference for the plant's path.

The shortest path from the pulley P to the insertion I that does not enter the ellipsoid
:math:`F(x) = \sum_i (x_i - C_i)^2/a_i^2 - 1 = 0` is a geodesic of the surface from I to a
leaving point T followed by the straight segment T -> P, tangent to the surface at T. On an
implicit surface a unit-speed geodesic x(l) obeys

.. math:: x'' = -\frac{x'^T \nabla^2 F\, x'}{|\nabla F|^2}\,\nabla F
          = -\frac{\sum_i x_i'^2/a_i^2}{\sum_i (x_i - C_i)^2/a_i^4}\;\frac{x - C}{a^2},

integrated here by scipy's DOP853 (rtol 1e-12) from :math:`x(0) = I` with the unit tangent
:math:`x'(0) = \cos\theta\, e_1 + \sin\theta\, e_2` (e_1 the plane-section direction toward
the pulley, e_2 the surface normal x e_1). Shooting: the two unknowns (:math:`\theta`, the arc
length :math:`\ell`) solve the two conditions that P lies on the tangent line at
:math:`x(\ell)` (the part of :math:`P - x(\ell)` normal to :math:`x'(\ell)` vanishes), by
scipy's least_squares from :math:`\theta = 0` and the arc of the sphere of radius |I - C|
(:func:`pineye.model.wrapping.sphere_path`'s closed form). The path wraps when the segment
P - I enters the ellipsoid at I: :math:`(P - I) \cdot \nabla F(I) < 0`. Nothing here uses
the plant's ellipsoid path (:func:`pineye.model.wrapping.ellipsoid_path`), which this checks.
The shooting is a solve of the solver protocol (:class:`~pineye.solving.SolverResult`):
CONVERGED when the distance of P from the tangent line at :math:`x(\ell)` is at most
``TOLERANCES.geodesic_m`` (m). Then :math:`L = \ell + |P - x(\ell)|`. For a
geodesic the tension at T along (P - T) does the virtual work of the length, so the moment
arm is :math:`T \times (P - T)/|P - T|` (about the frame's origin).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import NoSolutionError, Status
from ..model.globe import surface_ratio
from ..model.wrapping import sphere_path
from ..solving import TOLERANCES, SolverResult

#: scipy least_squares' ``status`` -> the protocol's (before the residual test; 0: max_nfev)
_LEAST_SQUARES_STATUS = {-1: Status.DIVERGED, 0: Status.MAX_ITERATIONS}


class NumericalPath(NamedTuple):
    """``aux`` of :func:`numerical_path`'s :class:`~pineye.solving.SolverResult` (whose
    ``value`` is the shooting's unknowns (theta rad, arc m), and whose ``residual``, read
    also as ``residual_m``, is the distance of P from the tangent line at T, m)."""

    length: float  # m
    arc_m: float  # the geodesic's length on the sclera (m)
    leaving_point: np.ndarray  # (3,) m
    moment_arm: np.ndarray  # (3,) m
    residual_name = "residual_m"


def _geodesic(x0, t0, length, centre, a2):
    from scipy.integrate import solve_ivp

    def rhs(_, y):
        x, v = y[:3], y[3:]
        g = (x - centre) / a2
        return np.concatenate([v, -(np.sum(v * v / a2) / np.sum(g * g)) * g])

    sol = solve_ivp(rhs, (0.0, length), np.concatenate([x0, t0]), method="DOP853",
                    rtol=1e-12, atol=1e-15)
    return sol.y[:3, -1], sol.y[3:, -1]


def numerical_path(pulley, insertion, centre, semi_axes) -> SolverResult:
    """The shortest wrapped path by geodesic shooting (module docstring), in the ellipsoid's
    frame (m); straight when the segment P - I clears the ellipsoid (no solve: 0
    iterations). A :class:`~pineye.solving.SolverResult`: ``value`` (theta rad, arc m),
    ``residual`` = ``residual_m`` (m), ``iterations`` the residual evaluations of scipy's
    least_squares, ``aux`` a :class:`NumericalPath` (read through the result:
    ``.length``, ``.arc_m``, ``.leaving_point``, ``.moment_arm``). Status CONVERGED, or
    (raised as :class:`~pineye.errors.NoSolutionError`, ``solver`` "geodesic")
    MAX_ITERATIONS (least_squares' evaluation limit), DIVERGED (improper or non-finite),
    STAGNATED (least_squares stopped with the residual above ``TOLERANCES.geodesic_m``)."""
    from scipy.optimize import least_squares

    p, i, c, semi = (np.asarray(x, dtype=float) for x in (pulley, insertion, centre,
                                                          semi_axes))
    semi = semi * float(surface_ratio(semi, i - c))  # the ellipsoid through the insertion
    a2 = semi**2
    normal = (i - c) / a2
    normal /= np.linalg.norm(normal)
    if np.dot(p - i, normal) >= 0:  # the segment clears the (convex) surface
        d = p - i
        return SolverResult(np.zeros(2), int(Status.CONVERGED), 0, 0.0,
                            NumericalPath(float(np.linalg.norm(d)), 0.0, i,
                                          np.cross(i, d / np.linalg.norm(d))))
    start = sphere_path(p - c, i - c)  # the arc on the sphere through I: a first guess
    toward = p - i
    e1 = toward - np.dot(toward, normal) * normal  # tangent, toward the pulley
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    # toward the pulley in the tangent plane: the geodesic's direction on a sphere, close
    # enough on the globe's ellipsoid to start the shooting
    scale = 1e3  # solve in mm

    def end(z):
        theta, length = z[0], z[1] / scale
        return _geodesic(i, np.cos(theta) * e1 + np.sin(theta) * e2, length, c, a2)

    def residual(z):
        x, v = end(z)
        d = p - x
        return scale * (d - np.dot(d, v) * v / np.dot(v, v))

    sol = least_squares(residual, [0.0, scale * float(start.arc_of_contact)], xtol=1e-15,
                        ftol=1e-15, gtol=1e-15)
    x, v = end(sol.x)
    d = p - x
    arc = float(sol.x[1]) / scale
    miss = float(np.linalg.norm(residual(sol.x))) / scale
    status = _LEAST_SQUARES_STATUS.get(int(sol.status), Status.CONVERGED)
    if status == Status.CONVERGED and not miss <= TOLERANCES.geodesic_m:
        status = Status.STAGNATED if np.isfinite(miss) else Status.DIVERGED
    if status != Status.CONVERGED:
        raise NoSolutionError(f"the geodesic shooting {status.message} (P misses the tangent "
                              f"line by {miss:.2e} m)", status=status, solver="geodesic",
                              value=miss, bound=TOLERANCES.geodesic_m)
    return SolverResult(np.array([float(sol.x[0]), arc]), int(status), int(sol.nfev), miss,
                        NumericalPath(arc + float(np.linalg.norm(d)), arc, x,
                                      np.cross(x, d / np.linalg.norm(d))))
