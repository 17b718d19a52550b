r"""OpenSim as an independent engine for pineye's mechanics (the oracle of the test suite).

:class:`OpenSimEye` wraps an initialised OpenSim model of one eye (exported by
:func:`pineye.interop.opensim.export_osim`, or UPAT's) and evaluates, at OpenSim coordinates
q (rad) and activations a, per muscle: path length L (m), fibre length (m), normalised fibre
length, the active and passive force-length multipliers, the tendon force (N) and the moment
arms about the three coordinates (m, OpenSim's ``computeMomentArm`` = generalized force per
newton of tension); and the net generalized force on the coordinates (N·m), which is minus
the inverse-dynamics residual at zero speed and zero acceleration (gravity is off in the
exported model, and the globe's mass centre is on the joint anyway):
:math:`Q_{net} = -\mathrm{ID}(q, \dot q = 0, \ddot q = 0)`.

:func:`pineye_state` evaluates the same quantities with pineye's plant (the JAX core), moment
arms and torques mapped to the coordinates by :math:`Q = J(q)^T \tau`
(:mod:`pineye.interop.conventions`). Equilibria are found by Newton on the coordinates
(:meth:`OpenSimEye.equilibrium`, finite-difference Jacobian) so that the OpenSim side uses
nothing of pineye's solvers; it returns the solver protocol's
:class:`~pineye.solving.SolverResult` (q* in rad, |Q_net| in N·m) under
:data:`~pineye.solving.TOLERANCES`.

Needs the ``opensim`` package.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..errors import NoSolutionError, SolverError, Status
from ..model.plant import muscle_state, orbital_torque
from .conventions import coordinate_axes, fick_orbital_torque, rotation_from_coordinates
from ..solving import TOLERANCES, SolverResult
from .opensim import load_opensim_model

FD_STEP_RAD = 1e-6  # central-difference step of the equilibrium's Jacobian (rad)
MAX_STEP_RAD = 0.15  # the equilibrium's Newton step is scaled to at most this (rad)


class OracleEquilibriumInfo(NamedTuple):
    """``aux`` of :meth:`OpenSimEye.equilibrium`'s :class:`~pineye.solving.SolverResult`:
    its ``value`` read also as ``coordinates`` (q*, rad), its ``residual`` as
    ``residual_nm`` (|Q_net(q*)|, N·m)."""

    value_name = "coordinates"
    residual_name = "residual_nm"


@dataclass(frozen=True)
class EngineState:
    """Per-muscle quantities (shape (6,) or (6, 3)) and the net generalized force (3,), SI."""

    path_length: np.ndarray
    fibre_length: np.ndarray
    fibre_length_norm: np.ndarray
    active_factor: np.ndarray
    passive_factor: np.ndarray
    tendon_force: np.ndarray
    moment_arm: np.ndarray  # (6, 3): per coordinate, m
    net_generalized_force: np.ndarray  # (3,) N·m


class OpenSimEye:
    r"""One eye in OpenSim, evaluated statically (see the module docstring).

    The muscles are Millard2012 muscles (the Hill law; activations set on the state) or
    PathSprings (pineye's LTI law, :func:`pineye.interop.opensim.export_osim`: the
    activations are in the resting lengths; pass ``resting_lengths`` (activations -> (6,) m,
    e.g. :func:`pineye.interop.opensim.lti_resting_lengths` of the patient) to evaluate other
    activations than the file's). ``pulley_coupling`` (6, 6): active pulleys by the rule the
    export states (:mod:`pineye.model.pulley`'s, evaluated here from OpenSim's kinematics):
    before each evaluation pulley i (path point 1, on the ground) is placed at
    :math:`P_{i,0} + s_i \hat a_i`, :math:`\hat a_i` the unit origin -> pulley axis of the
    file's points, :math:`s_i \hat a_{i,x} = \sum_j C_{ij} (x_j(q) - x_j(0))`, x_j the
    ground x of insertion j as OpenSim places it (held fixed where
    :math:`|\hat a_{i,x}| \le 10^{-3}`). The pulley is a fixed point of the ground at each
    gaze: its reaction is on the orbit, not the globe.
    """

    def __init__(self, text_or_path, *, pulley_coupling=None, resting_lengths=None):
        import opensim as osim

        self._osim = osim
        self.model, self.state = load_opensim_model(text_or_path)
        cs = self.model.getCoordinateSet()
        if cs.getSize() < 3:
            raise SolverError("the OpenSim model has fewer than three coordinates")
        self.coordinates = [cs.get(i) for i in range(3)]
        muscles = self.model.getMuscles()
        if muscles.getSize():
            self.kind = "millard"
            self.muscles = [osim.Millard2012EquilibriumMuscle.safeDownCast(muscles.get(i))
                            for i in range(muscles.getSize())]
        else:
            self.kind = "spring"
            forces = self.model.getForceSet()
            self.muscles = [osim.PathSpring.safeDownCast(forces.get(i))
                            for i in range(forces.getSize())
                            if osim.PathSpring.safeDownCast(forces.get(i)) is not None]
        self._resting = resting_lengths
        self._points = [osim.GeometryPath.safeDownCast(self._path(mu)).getPathPointSet()
                        for mu in self.muscles]
        self._coupling = None if pulley_coupling is None else np.asarray(pulley_coupling, float)
        if self._coupling is not None and np.any(self._coupling):
            self._setup_pulleys()
        else:
            self._coupling = None
        self.solver = osim.InverseDynamicsSolver(self.model)
        self._udot = osim.Vector(self.model.getNumSpeeds(), 0.0)

    def _path(self, mu):
        return mu.getPath() if self.kind == "spring" else mu.getGeometryPath()

    def _point(self, i, k):
        return self._osim.PathPoint.safeDownCast(self._points[i].get(k))

    def _setup_pulleys(self):
        loc = lambda v: np.array([v.get(0), v.get(1), v.get(2)])  # noqa: E731
        self._origin = np.array([loc(self._point(i, 0).get_location())
                                 for i in range(len(self.muscles))])
        self._pulley0 = np.array([loc(self._point(i, 1).get_location())
                                  for i in range(len(self.muscles))])
        self._insertion = np.array([loc(self._point(i, 2).get_location())
                                    for i in range(len(self.muscles))])
        self._body = self._point(0, 2).getParentFrame()
        axis = self._pulley0 - self._origin
        self._axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        self._x0 = self._insertion_x()

    def _insertion_x(self):
        s, V = self.state, self._osim.Vec3
        self.model.realizePosition(s)
        return np.array([self._body.findStationLocationInGround(s, V(*map(float, p))).get(0)
                         for p in self._insertion])

    def pulley_positions(self) -> np.ndarray:
        """The pulley points (6, 3) m at the state's coordinates (the rule of the class
        docstring); the primary-gaze points for fixed pulleys."""
        if self._coupling is None:
            loc = lambda v: np.array([v.get(0), v.get(1), v.get(2)])  # noqa: E731
            return np.array([loc(self._point(i, 1).get_location())
                             for i in range(len(self.muscles))])
        shift = self._coupling @ (self._insertion_x() - self._x0)
        ax = self._axis[:, 0]
        movable = np.abs(ax) > 1e-3
        slide = np.where(movable, shift / np.where(movable, ax, 1.0), 0.0)
        return self._pulley0 + slide[:, None] * self._axis

    def _set(self, q, activations):
        s = self.state
        a = np.asarray(activations, dtype=float)
        for c, value in zip(self.coordinates, np.asarray(q, dtype=float)):
            c.setValue(s, float(value), False)
            c.setSpeedValue(s, 0.0)
        if self._coupling is not None:
            for i, p in enumerate(self.pulley_positions()):
                self._point(i, 1).setLocation(self._osim.Vec3(*map(float, p)))
            for c, value in zip(self.coordinates, np.asarray(q, dtype=float)):
                c.setValue(s, float(value), False)  # the paths see the moved points
        if self.kind == "millard":
            for mu, x in zip(self.muscles, a):
                mu.setActivation(s, float(x))
        elif self._resting is not None:
            for mu, x in zip(self.muscles, np.asarray(self._resting(a), dtype=float)):
                mu.setRestingLength(float(x))
        self.model.realizeDynamics(s)

    def net_generalized_force(self, q, activations) -> np.ndarray:
        """Q_net (3,) N·m at coordinates q (rad), zero speed."""
        self._set(q, activations)
        tau = self.solver.solve(self.state, self._udot)
        return -np.array([tau.get(i) for i in range(3)])

    def evaluate(self, q, activations) -> EngineState:
        """Every compared quantity at q (rad) and activations (6,)."""
        Q = self.net_generalized_force(q, activations)
        s = self.state
        rows = []
        for mu in self.muscles:
            if self.kind == "spring":  # a PathSpring has no fibre: its tension only
                rows.append([mu.getLength(s), np.nan, np.nan, np.nan, np.nan, mu.getTension(s)])
                continue
            rows.append([mu.getLength(s), mu.getFiberLength(s), mu.getNormalizedFiberLength(s),
                         mu.getActiveForceLengthMultiplier(s), mu.getPassiveForceMultiplier(s),
                         mu.getTendonForce(s)])
        rows = np.array(rows)
        arms = np.array([[mu.computeMomentArm(s, c) for c in self.coordinates]
                         for mu in self.muscles])
        return EngineState(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4],
                           rows[:, 5], arms, Q)

    def equilibrium(self, activations, q0=(0.0, 0.0, 0.0), tol_nm=None,
                    max_iterations=None, step_rad=FD_STEP_RAD) -> SolverResult:
        r"""The coordinates :math:`q^*` (rad) with :math:`Q_{net}(q^*) = 0`, as a
        :class:`~pineye.solving.SolverResult`: Newton
        :math:`q \leftarrow q - s\,J^{-1} Q_{net}(q)`, J the central-difference Jacobian
        (step ``step_rad``, N·m/rad), the step scaled by :math:`s \le 1` to at most
        ``MAX_STEP_RAD``; it stops when :math:`|Q_{net}(q)| <` ``tol_nm`` (default
        ``TOLERANCES.oracle_torque_nm``) within ``max_iterations`` evaluations of the
        Jacobian (default ``TOLERANCES.max_iterations``).

        ``value``: q* (3,) rad (read also as ``coordinates``); ``residual``:
        :math:`|Q_{net}(q^*)|` in N·m (read also as ``residual_nm``); ``iterations``: the
        Newton steps taken; ``status``: CONVERGED, or (raised) MAX_ITERATIONS, DIVERGED (a
        non-finite force or a singular Jacobian). A solve without an answer raises
        :class:`~pineye.errors.NoSolutionError` with that status (``solver`` =
        "opensim_equilibrium"); nothing of pineye's solvers is used."""
        tol = TOLERANCES.oracle_torque_nm if tol_nm is None else float(tol_nm)
        limit = TOLERANCES.max_iterations if max_iterations is None else int(max_iterations)
        q = np.asarray(q0, dtype=float).copy()
        status, k = Status.MAX_ITERATIONS, 0
        while True:
            Q = self.net_generalized_force(q, activations)
            norm = float(np.linalg.norm(Q))
            if not np.isfinite(norm):
                status = Status.DIVERGED
                break
            if norm < tol:
                status = Status.CONVERGED
                break
            if k >= limit:
                break
            J = np.empty((3, 3))
            for j in range(3):
                dq = np.zeros(3)
                dq[j] = step_rad
                J[:, j] = (self.net_generalized_force(q + dq, activations)
                           - self.net_generalized_force(q - dq, activations)) / (2 * step_rad)
            try:
                step = -np.linalg.solve(J, Q)
            except np.linalg.LinAlgError:
                status = Status.DIVERGED
                break
            size = np.linalg.norm(step)
            q = q + step * min(1.0, MAX_STEP_RAD / max(size, 1e-300))
            k += 1
        result = SolverResult(q, int(status), k, norm, OracleEquilibriumInfo())
        if status != Status.CONVERGED:
            raise NoSolutionError(
                f"the OpenSim equilibrium {status.message} (|Q| = {norm:.2e} N·m after {k} "
                f"Newton steps, tolerance {tol:g} N·m)", status=status,
                solver="opensim_equilibrium", value=tuple(float(x) for x in q), bound=tol)
        return result


def pineye_state(patient, q, activations, tissue: str = "log") -> EngineState:
    """pineye's plant at OpenSim coordinates q (rad): the same quantities as OpenSimEye.

    tissue: 'log' (pineye's orbital law on log R) or 'fick' (UPAT's law per coordinate)."""
    q = jnp.asarray(q, dtype=float)
    R = rotation_from_coordinates(q)
    a = jnp.asarray(activations, dtype=float)
    s = muscle_state(R, a, patient)
    J = coordinate_axes(q)
    arms = s.moment_arm @ J  # (6, 3): J^T (r x d) per muscle
    muscle_torque = jnp.sum(s.tension[:, None] * s.moment_arm, axis=0)
    if tissue == "log":
        tissue_torque = orbital_torque(R, patient)
    elif tissue == "fick":
        tissue_torque = fick_orbital_torque(R, patient.orbital_k_linear, patient.orbital_k_cubic)
    else:
        raise ValueError(f"tissue must be 'log' or 'fick', got {tissue!r}")
    Q = J.T @ (muscle_torque + tissue_torque)
    fibre = s.path_length - patient.tendon_slack_length
    return EngineState(*(np.asarray(x) for x in (s.path_length, fibre, s.fibre_length_norm,
                                                 s.active_factor, s.passive_factor, s.tension,
                                                 arms, Q)))


# ----------------------------------------------------------------------------- agreement

#: Gazes of the oracle grid: (abduction, elevation, extorsion) in degrees.
GAZES_DEG = ((0, 0, 0), (15, 0, 0), (-15, 0, 0), (0, 15, 0), (0, -15, 0), (0, 0, 15),
             (0, 0, -15), (20, 20, 0), (20, -20, 0), (-20, 20, 0), (-20, -20, 0))
# Below this passive factor the relative error of f_P is not reported (its toe region).
PASSIVE_FLOOR = 0.005


def agreement(patient_model, eye: OpenSimEye, activations, gazes_deg=GAZES_DEG,
              tissues=("fick", "log")) -> list[dict]:
    """Per gaze, the largest relative difference pineye vs OpenSim of each compared quantity.

    Lengths, force factors and tendon forces: max over muscles of |Δ|/|OpenSim|
    (f_P only where OpenSim's f_P > PASSIVE_FLOOR); moment arms: max over muscles and
    coordinates of |Δ| / |that muscle's moment-arm vector|; net torque: |ΔQ| / |Q_OpenSim|
    with pineye's tissue law on log R ('log') and with UPAT's per-coordinate law ('fick'), and
    |ΔQ| in N·mm. At primary gaze Q ≈ 0 (the activations hold it), so the net torque is
    compared relative to the torque scale Σ_i F_i |r_i| there.
    """
    from .conventions import coordinates_from_clinical

    side = patient_model.side
    rows = []
    for g in gazes_deg:
        q = np.asarray(coordinates_from_clinical(np.radians(g), side))
        o = eye.evaluate(q, activations)
        row = {"gaze_deg": tuple(g)}
        for tissue in tissues:
            p = pineye_state(patient_model.patient, q, activations, tissue)
            dQ = np.linalg.norm(p.net_generalized_force - o.net_generalized_force)
            scale = np.linalg.norm(o.net_generalized_force)
            if g == (0, 0, 0):
                scale = float(np.sum(np.abs(o.tendon_force)
                                     * np.linalg.norm(o.moment_arm, axis=1)))
            row[f"torque_{tissue}"] = dQ / scale
            row[f"torque_{tissue}_nmm"] = dQ * 1e3
        def rel(a, b):  # nan where OpenSim does not state the quantity (a PathSpring)
            return float(np.max(np.abs(a - b) / np.abs(b))) if np.all(np.isfinite(b)) else np.nan

        row["path_length"] = rel(p.path_length, o.path_length)
        row["fibre_length"] = rel(p.fibre_length, o.fibre_length)
        row["active_factor"] = rel(p.active_factor, o.active_factor)
        big = o.passive_factor > PASSIVE_FLOOR
        row["passive_factor"] = (rel(p.passive_factor[big], o.passive_factor[big])
                                 if np.any(big) else
                                 (np.nan if np.any(np.isnan(o.passive_factor)) else 0.0))
        row["tendon_force"] = rel(p.tendon_force, o.tendon_force)
        row["moment_arm"] = float(np.max(np.abs(p.moment_arm - o.moment_arm)
                                         / np.linalg.norm(o.moment_arm, axis=1, keepdims=True)))
        rows.append(row)
    return rows


COLUMNS = ("path_length", "fibre_length", "active_factor", "passive_factor", "tendon_force",
           "moment_arm", "torque_fick", "torque_log", "torque_log_nmm")


def format_agreement(title: str, rows: list[dict]) -> str:
    """The agreement table as text (relative differences; the last column in N·mm)."""
    head = f"{'gaze (abd, elev, extor) deg':<28}" + "".join(f"{c:>15}" for c in COLUMNS)
    lines = [title, head]
    for r in rows:
        g = "(%+d, %+d, %+d)" % r["gaze_deg"]
        lines.append(f"{g:<28}" + "".join(f"{r[c]:>15.2e}" for c in COLUMNS))
    worst = {c: np.nanmax([r[c] for r in rows]) if not all(np.isnan(r[c]) for r in rows)
             else np.nan for c in COLUMNS}
    lines.append(f"{'max':<28}" + "".join(f"{worst[c]:>15.2e}" for c in COLUMNS))
    return "\n".join(lines)
