r"""The pathology fitted to a measured field of gaze: least squares over every position at once.

**Model.** For each measured position (Fick target (h, v), head-referenced) the healthy
twin's innervation holds the target (Hering's law, :mod:`pineye.solvers.versions`); the
patient's eye, carrying the pathology with parameters x, settles at its equilibrium; its
deviation in PD (horizontal + = exo, vertical + = hyper; 100 tan of the Fick-angle
difference) and torsion (deg, + = excyclo) are compared with the measurement.

**Kinds** (the pathologies plans use, :mod:`pineye.surgery.pathology`; ``--pathology``):

* ``comitant`` (default; innervational): the eye receives the healthy command for the gaze
  (h + dh, v + dv): x = (dh, dv), the horizontal offset (deg of abduction, exo +) and the
  vertical offset (deg of elevation, hyper +). dv is fitted only when the data identify it
  (below); the surgery then changes the muscles, not the command.
* ``overacting``: the operated muscle's F_max x k (k in ``FORCE_RATIO_RANGE``), healthy command.
* ``paretic``: the antagonist of the operated muscle (LR for an esotropia, MR for an
  exotropia) with F_max x k (k in ``PARETIC_RATIO_RANGE``), healthy command.

**Fit.** Gauss-Newton on :math:`\min_x \sum_i w_i\, (d_i(x) - m_i)^2` over the given
components of every distance position (horizontal and vertical PD, torsion in degrees when
given; a component left empty is not fitted; all weighted 1: a degree of torsion counts as a
PD). The Jacobian :math:`\partial d_i/\partial x` is forward-mode through every gaze's
equilibrium (the implicit tangent of :func:`pineye.solvers.equilibrium.equilibrium`): for
the strength kinds along dk of the carrier's F_max; for ``comitant`` along the command's
tangent :math:`da_i/dx` = the activation QP's implicit derivative
(:func:`pineye.solvers.activation.activation_tangent`) along the derivative of the commanded
Listing rotation (:func:`pineye.solvers.versions.listing_rotation_array`). All nine gazes are
one vmapped, jitted program shared by every kind (the tangents are its inputs). Steps are
kept inside each parameter's bounds. Near measurements are read and reported but not fitted
(the static model has no vergence).

**Identifiability: how many parameters the data identify.** Each parameter is measured in a
*typical step* :math:`D_j` (1 deg for an offset, 0.1 for a force ratio: changes of a size
that matters clinically); the scaled Gauss-Newton Hessian :math:`H_s = D J^T W J D` (PD^2 per
step^2) is identifiable when its condition number :math:`\lambda_{max}/\lambda_{min}` is below
``MAX_CONDITION`` (1e8) and every parameter moves the fitted values by at least
``MIN_SENSITIVITY_PD`` (1e-3 PD per typical step, :math:`\sqrt{(H_s)_{jj}}`). Starting from
the kind's full set, an *optional* parameter (comitant's vertical offset) that fails this is
fixed at 0 and the reduction reported (e.g. a table with no vertical values gives the
vertical offset a column ~1e-6 of the horizontal one: condition ~1e12, reduced to the
horizontal offset); a kind whose required parameters fail it is refused
(:class:`~pineye.errors.NoSolutionError`, status ``NOT_IDENTIFIABLE``), as is a fit pinned
at a bound.

**Uncertainty.** With m fitted values and p parameters, :math:`s^2 = RSS/(m - p)` (when
m > p) gives the covariance :math:`s^2 (J^T W J)^{-1}` (the Gauss-Newton Hessian): each
parameter's SD, in its reported unit. With m = p there is no residual degree of freedom and
the SD is not estimable (None). A single primary measurement of the horizontal deviation
reproduces :func:`pineye.surgery.planning.plan`'s pathology for every kind.

**The plan that follows** (:func:`plan_measured`) is :func:`pineye.surgery.planning.plan`'s
recession for the fitted pathology (the primary-gaze command of the fitted offsets, or the
fitted carrier's F_max).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError, NoSolutionError, Status
from ..options import ModelOptions, model_options
from ..records import Record
from ..solving import TOLERANCES, SolverResult
from .pathology import aligned_command
from ..solvers.activation import activation_tangent
from ..solvers.equilibrium import equilibrium
from ..solvers.versions import clinical_fick, listing_rotation_array
from .measurements import MAX_PD, POSITIONS, Measurements, read_measurements
from .results import PLAN_RESULT_NAMES, PlanResult, StepInfo
from .pathology import (FORCE_RATIO_RANGE, PARETIC_RATIO_RANGE, pathological_muscle,
                        with_force_ratio)

MAX_CONDITION = 1e8
MIN_SENSITIVITY_PD = 1e-3
MAX_ITERATIONS = TOLERANCES.max_fit_iterations  # the solver protocol's one configuration
STEP_TOLERANCE = 1e-10
MAX_PARAMETERS = 2  # tangents are padded to this many: one compiled program for every kind
MAX_OFFSET_RAD = math.atan(MAX_PD / 100.0)  # 45 deg: the largest deviation measured


@dataclass(frozen=True)
class Parameter:
    """One fitted parameter: internal SI value x, reported as x * ``scale`` in ``unit``."""

    name: str
    unit: str
    scale: float  # reported per internal unit (deg per rad, or 1)
    typical_step: float  # internal units (the identifiability scaling D)
    bounds: tuple  # internal units
    optional: bool = False  # dropped (fixed at 0) when the data do not identify it
    description: str = ""


_DEG = math.degrees(1.0)
_H_OFFSET = Parameter("horizontal_offset_deg", "deg", _DEG, math.radians(1.0),
                      (-MAX_OFFSET_RAD, MAX_OFFSET_RAD), False,
                      "abduction added to the command of every gaze (exo +)")
_V_OFFSET = Parameter("vertical_offset_deg", "deg", _DEG, math.radians(1.0),
                      (-MAX_OFFSET_RAD, MAX_OFFSET_RAD), True,
                      "elevation added to the command of every gaze (charted eye hyper +)")


def _ratio(range_, what):
    return Parameter("force_ratio", "x nominal F_max", 1.0, 0.1, range_, False, what)


KIND_PARAMETERS = {
    "comitant": (_H_OFFSET, _V_OFFSET),
    "overacting": (_ratio(FORCE_RATIO_RANGE, "F_max of the operated muscle"),),
    "paretic": (_ratio(PARETIC_RATIO_RANGE, "F_max of the operated muscle's antagonist"),),
}


def _field(k, acts, patient, carrier, starts, targets):
    """Deviations (9, 3) (PD, PD, deg; clinical signs) of the eye whose ``carrier`` muscle
    has F_max x k, driven by ``acts`` (9, 6), from ``starts``, against ``targets``."""
    sick = with_force_ratio(patient, carrier, k)

    def one(a, R0, R_t):
        eq = equilibrium(a, sick, R0)
        d = clinical_fick(eq.rotation, patient.side) - clinical_fick(R_t, patient.side)
        out = jnp.array([100.0 * jnp.tan(d[0]), 100.0 * jnp.tan(d[1]), jnp.degrees(d[2])])
        return out, eq.converged & eq.stable

    return jax.vmap(one)(acts, starts, targets)


@jax.jit
def _field_and_jacobian(k, acts, dk, dacts, patient, carrier, starts, targets):
    """The field and its derivatives along each parameter's tangent (dk (P,), dacts
    (P, 9, 6)): J (P, 9, 3), forward-mode through every gaze's implicit equilibrium."""
    d, ok = _field(k, acts, patient, carrier, starts, targets)
    f = lambda k_, a_: _field(k_, a_, patient, carrier, starts, targets)[0]  # noqa: E731
    J = jax.vmap(lambda t, ta: jax.jvp(f, (k, acts), (t, ta))[1])(dk, dacts)
    return d, ok, J


@jax.jit
def _command_tangents(abduction_rad, elevation_rad, acts, patient, alpha, tone):
    """Commanded Listing rotations (9, 3, 3) of the comitant eye and the command's
    derivatives (2, 9, 6) in the horizontal and vertical offsets (per rad)."""

    def one(h, v, a):
        R = listing_rotation_array(h, v, patient.side)
        dRh = jax.jvp(lambda x: listing_rotation_array(x, v, patient.side), (h,), (1.0,))[1]
        dRv = jax.jvp(lambda x: listing_rotation_array(h, x, patient.side), (v,), (1.0,))[1]
        return R, jnp.stack([activation_tangent(R, dRh, a, patient, alpha, tone),
                             activation_tangent(R, dRv, a, patient, alpha, tone)])

    R, da = jax.vmap(one)(abduction_rad, elevation_rad, acts)
    return R, jnp.transpose(da, (1, 0, 2))


@dataclass(frozen=True)
class PositionResidual(Record):
    """One gaze position (``position``) of a :class:`MeasurementFit`: measured
    (``measured_horizontal_pd``, ``measured_vertical_pd``, ``measured_torsion_deg``),
    modelled (``model_horizontal_pd``, ``model_vertical_pd``, ``model_torsion_deg``) and
    residual, model - measured (``residual_horizontal_pd``, ``residual_vertical_pd``,
    ``residual_torsion_deg``) deviations; horizontal and vertical in PD (+ = exo, + = the
    charted eye hyper), torsion in deg (+ = excyclo); None where not measured."""

    position: str
    measured_horizontal_pd: float
    measured_vertical_pd: float | None
    measured_torsion_deg: float | None
    model_horizontal_pd: float
    model_vertical_pd: float
    model_torsion_deg: float
    residual_horizontal_pd: float  # model - measured
    residual_vertical_pd: float | None
    residual_torsion_deg: float | None


@dataclass(frozen=True)
class MeasurementFit(Record):
    """The pathology fitted to a measured field of gaze (:func:`fit_measurements`).
    ``to_dict``/``to_json``: :mod:`pineye.records` (a non-finite condition number, from a
    singular Hessian, is written as null).

    Attributes:

    - ``patient``; ``kind`` ("exo"/"eso"); ``muscle``: the operated muscle;
      ``pathology``: "comitant", "overacting" or "paretic"; ``pathology_muscle``: the
      muscle whose F_max is fitted (None: comitant).
    - ``parameters``: name -> fitted value, in the unit ``parameter_units`` gives (deg for
      the comitant offsets, a dimensionless multiple for a force ratio); ``parameter_sd``:
      name -> 1 SD in that unit (None when not estimable); ``fixed_parameters``: name -> the
      value it was held at (not identified by the data).
    - ``n_values``: measured values fitted; ``n_parameters``: parameters fitted;
      ``rms_residual``: the RMS of model - measured (PD; deg for torsion);
      ``condition_number``: of the scaled Gauss-Newton Hessian (dimensionless; module
      docstring); ``min_sensitivity_pd``: the smallest sqrt((H_s)_jj), PD per typical step;
      ``identifiable`` and ``identifiability``: the decision, as a flag and in words.
    - ``converged``, ``iterations`` and ``status`` (a :class:`~pineye.errors.Status` name):
      how the Gauss-Newton iteration ended.
    - ``residuals``: one :class:`PositionResidual` per distance position;
      ``near_not_fitted``: the near positions given (not fitted by the static model);
      ``lateral_deg``, ``vertical_deg``: the gaze angles of the field (deg).
    - ``recession_mm``: r* planned on the fitted pathology (mm of sclera; None if none);
      ``notes``; ``wall_time_s`` (s).
    """

    patient: str
    kind: str
    muscle: str
    pathology: str
    pathology_muscle: str | None
    parameters: dict[str, float]
    parameter_sd: dict[str, float | None]
    parameter_units: dict[str, str]
    fixed_parameters: dict[str, float]
    n_values: int
    n_parameters: int
    rms_residual: float
    condition_number: float
    min_sensitivity_pd: float
    identifiable: bool
    identifiability: str
    converged: bool
    iterations: int
    residuals: list[PositionResidual]
    near_not_fitted: list
    lateral_deg: float
    vertical_deg: float
    recession_mm: float | None
    notes: list[str]
    wall_time_s: float = 0.0
    status: str = "CONVERGED"

    def solver_result(self) -> SolverResult:
        """The fit as the solver protocol's result: value = the fitted parameters (dict,
        units of ``parameter_units``), residual = the RMS residual (PD)."""
        return SolverResult(dict(self.parameters), int(Status[self.status]), self.iterations,
                            self.rms_residual)


def identifiability(Jw, steps):
    """(condition number, smallest sensitivity in PD per typical step) of the scaled
    Gauss-Newton Hessian :math:`D J^T W J D` for the weighted Jacobian ``Jw`` (m, p) and
    the typical steps D (p,) (module docstring)."""
    Js = np.asarray(Jw) * np.asarray(steps)[None, :]
    Hs = Js.T @ Js
    sens = float(np.sqrt(max(float(np.min(np.diag(Hs))), 0.0)))
    ev = np.linalg.eigvalsh(Hs)
    cond = float(ev.max() / ev.min()) if ev.min() > 0 else math.inf
    return cond, sens


def _identified(cond, sens) -> bool:
    return cond < MAX_CONDITION and sens >= MIN_SENSITIVITY_PD


def _as_measurements(measurements) -> Measurements:
    from .measurements import measurements_from_records

    if isinstance(measurements, Measurements):
        return measurements
    if isinstance(measurements, (list, tuple)):
        return measurements_from_records(list(measurements))
    return read_measurements(measurements)


def _fit_field(measurements, kind, opts: ModelOptions, patient, muscle=None):
    """(MeasurementFit, PathologyModel, PatientModel, healthy ActivationResult, tone,
    tone source, operated muscle, timings) for the model options ``opts``."""
    from ..solvers.versions import innervation, nine_gaze_positions
    from . import arguments, calibrations, stepwise

    t0 = time.perf_counter()
    measurements = _as_measurements(measurements)
    pathology = opts.pathology
    params = KIND_PARAMETERS[pathology]
    tone, tone_source = calibrations.resolve_tone(opts.tone, opts.calibration)
    alpha, tone, solver = arguments.check_solver_input(opts.alpha, tone, opts.solver)
    primary = measurements.primary
    muscle = arguments.check_pathology_input(abs(primary.horizontal_pd), kind, muscle)
    if (primary.horizontal_pd > 0) != (kind == "exo"):
        raise InputError(f"the primary measurement is {primary.horizontal_pd:+g} PD "
                         f"({'exo' if primary.horizontal_pd > 0 else 'eso'}tropia) but kind "
                         f"is {kind!r}")
    pm = arguments.resolve_patient(patient, opts.pulleys, opts.force_law, opts.objective,
                                  opts.paths)
    side = float(pm.patient.side)
    positions = {g.name: g for g in nine_gaze_positions(measurements.lateral_deg,
                                                         measurements.vertical_deg)}
    order = [positions[p] for p in POSITIONS]
    abd = np.radians([side * g.horizontal_deg for g in order])
    ele = np.radians([g.vertical_deg for g in order])
    healthy = innervation(pm.patient, np.degrees(abd), np.degrees(ele), alpha=alpha,
                          tone=tone, solver=solver)
    targets = jnp.asarray(healthy.targets)
    act = stepwise.healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
    meas = np.zeros((9, 3))
    w = np.zeros((9, 3))
    given = {r.position: r for r in measurements.distance}
    for i, p in enumerate(POSITIONS):
        r = given.get(p)
        if r is None:
            continue
        meas[i] = (r.horizontal_pd, r.vertical_pd or 0.0, r.torsion_deg or 0.0)
        w[i] = (1.0, 0.0 if r.vertical_pd is None else 1.0, 0.0 if r.torsion_deg is None else 1.0)
    carrier_name = pathological_muscle(pathology, muscle)
    carrier = jnp.asarray(stepwise.MUSCLE_MASKS[carrier_name or muscle])
    comitant = pathology == "comitant"
    zeros_t = jnp.zeros((MAX_PARAMETERS, 9, 6))

    def evaluate(x):
        """(deviations (9, 3), ok (9,), J (9, 3, p_all), commanded primary activations)."""
        if comitant:
            cmd = innervation(pm.patient, np.degrees(abd + x[0]), np.degrees(ele + x[1]),
                              alpha=alpha, tone=tone, solver=solver)
            acts = jnp.asarray(cmd.activations)
            starts, dacts = _command_tangents(jnp.asarray(abd + x[0]), jnp.asarray(ele + x[1]),
                                              acts, pm.patient, alpha, jnp.asarray(tone))
            k, dk = jnp.asarray(1.0), jnp.zeros(MAX_PARAMETERS)
        else:
            acts, starts, dacts = jnp.asarray(healthy.activations), targets, zeros_t
            k, dk = jnp.asarray(x[0]), jnp.eye(MAX_PARAMETERS)[0]
        d, ok, J = _field_and_jacobian(k, acts, dk, dacts, pm.patient, carrier, starts,
                                       targets)
        J = np.moveaxis(np.asarray(J), 0, -1)[:, :, :len(params)]
        return np.asarray(d), np.asarray(ok), J, np.asarray(acts[0])

    # initial values: the primary measurement alone
    if comitant:
        x = np.array([math.atan(primary.horizontal_pd / 100.0),
                      math.atan((primary.vertical_pd or 0.0) / 100.0)])
    else:
        try:
            x = np.array([stepwise.explain_deviation(
                pm, act.activations, muscle, kind, abs(primary.horizontal_pd), pathology,
                alpha=alpha, tone=tone, solver=solver).force_ratio])
        except NoSolutionError:
            lo_, hi_ = params[0].bounds
            x = np.array([min(max(1.0, lo_), hi_ - 0.05 * (hi_ - lo_))])
    lo = np.array([q.bounds[0] for q in params])
    hi = np.array([q.bounds[1] for q in params])
    steps = np.array([q.typical_step for q in params])
    m_used = int(w.sum())
    active = list(range(len(params)))
    fixed, notes = {}, []

    def weighted(J):
        return (w[:, :, None] * J).reshape(-1, len(params))

    def check(where):
        d, ok, J, a0 = evaluate(x)
        if not np.all(ok[np.any(w > 0, axis=1)]):
            raise NoSolutionError(
                f"a measured gaze has no stable equilibrium with the {pathology} pathology at "
                f"{_describe(params, x)} ({where})", status=Status.INNER_FAILED, solver="measured_fit")
        return d, J, a0

    # how many parameters the data identify: drop optional ones the Hessian cannot see
    d, J, a0 = check("initial values")
    while True:
        cond, sens = identifiability(weighted(J)[:, active], steps[active])
        if _identified(cond, sens):
            break
        optional = [j for j in active if params[j].optional]
        if not optional:
            raise NoSolutionError(
                f"the measurements do not identify the {pathology} pathology's "
                f"{', '.join(params[j].name for j in active)} (scaled condition number "
                f"{cond:.3g}, limit {MAX_CONDITION:g}; smallest sensitivity {sens:.3g} PD per "
                f"typical step, limit {MIN_SENSITIVITY_PD:g})", status=Status.NOT_IDENTIFIABLE, solver="measured_fit",
                value=cond, bound=MAX_CONDITION)
        j = optional[-1]
        active.remove(j)
        x[j] = 0.0
        fixed[params[j].name] = 0.0
        notes.append(f"{params[j].name} not identified by the data (scaled condition number "
                     f"{cond:.3g} >= {MAX_CONDITION:g} or sensitivity {sens:.3g} < "
                     f"{MIN_SENSITIVITY_PD:g} PD per {params[j].typical_step * params[j].scale:g}"
                     f" {params[j].unit}): fixed at 0, fitted "
                     f"{', '.join(params[i].name for i in active)} only")
        d, J, a0 = check("reduced parameter set")

    converged, it = False, 0
    for it in range(1, MAX_ITERATIONS + 1):
        r = (w * (d - meas)).ravel()
        step = np.linalg.lstsq(weighted(J)[:, active], -r, rcond=None)[0]
        new = x.copy()
        new[active] = np.clip(x[active] + step, lo[active], hi[active])
        size = float(np.max(np.abs(new - x) / steps))
        x = new
        d, J, a0 = check(f"Gauss-Newton iteration {it}")
        if size < STEP_TOLERANCE:
            converged = True
            break
    res = w * (d - meas)
    Jw = weighted(J)[:, active]
    cond, sens = identifiability(Jw, steps[active])
    if not _identified(cond, sens):
        raise NoSolutionError(
            f"at the fitted {_describe(params, x)} the measurements no longer identify the "
            f"{pathology} pathology (scaled condition number {cond:.3g}, smallest sensitivity "
            f"{sens:.3g} PD per typical step)", status=Status.NOT_IDENTIFIABLE, solver="measured_fit", value=cond,
            bound=MAX_CONDITION)
    at_bound = [j for j in active if x[j] <= lo[j] or x[j] >= hi[j]]
    if at_bound:
        raise NoSolutionError(f"the fitted {pathology} pathology is pinned at its bound "
                              f"({_describe(params, x)}): the field is not explained by this "
                              "pathology", status=Status.AT_BOUND, solver="measured_fit", value=float(x[at_bound[0]]))
    rss = float(np.sum(res ** 2))
    dof = m_used - len(active)
    names = [params[j].name for j in active]
    if dof > 0:
        cov = rss / dof * np.linalg.inv(Jw.T @ Jw)
        sd = {n: float(math.sqrt(cov[k, k]) * params[j].scale)
              for k, (j, n) in enumerate(zip(active, names))}
    else:
        sd = {n: None for n in names}
        notes.append("as many parameters as fitted values: no residual degree of freedom, "
                     "the parameters' SD is not estimable")
    decision = (f"{len(active)} of {len(params)} parameter(s) identified: scaled condition "
                f"number {cond:.3g} < {MAX_CONDITION:g}, smallest sensitivity {sens:.3g} >= "
                f"{MIN_SENSITIVITY_PD:g} PD per typical step")
    rows = []
    for i, p in enumerate(POSITIONS):
        m = given.get(p)
        if m is None:
            continue
        rows.append(PositionResidual(
            p, m.horizontal_pd, m.vertical_pd, m.torsion_deg, float(d[i, 0]), float(d[i, 1]),
            float(d[i, 2]), float(d[i, 0] - m.horizontal_pd),
            None if m.vertical_pd is None else float(d[i, 1] - m.vertical_pd),
            None if m.torsion_deg is None else float(d[i, 2] - m.torsion_deg)))
    near = [r.position for r in measurements.rows if r.near]
    if near:
        notes.append("near measurements read but not fitted (no vergence in the static "
                     "model): " + ", ".join(near))
    mask = stepwise.MUSCLE_MASKS[muscle]
    if comitant:  # the recession fit holds the aligned eye's command (model.innervation)
        own = stepwise.comitant_command(pm, 0.0, alpha=alpha, tone=tone, solver=solver,
                                        vertical_offset_rad=float(x[1]))
        aligned = aligned_command(np.asarray(a0), np.asarray(own.activations))
        path = stepwise.PathologyModel(pathology, None, 1.0, aligned, float(x[0]), it, mask,
                                       float(x[1]))
    else:
        path = stepwise.PathologyModel(pathology, carrier_name, float(x[0]),
                                       np.asarray(act.activations), 0.0, it,
                                       stepwise.MUSCLE_MASKS[carrier_name])
    _, r_mm = stepwise.fit_planned_recession(pm, path.activations, mask, path.force_ratio,
                                             muscle, abs(primary.horizontal_pd),
                                             path.pathology_mask)
    fit = MeasurementFit(
        patient=pm.name if pm.path is None else str(pm.path), kind=kind, muscle=muscle,
        pathology=pathology, pathology_muscle=carrier_name,
        parameters={params[j].name: float(x[j] * params[j].scale) for j in active},
        parameter_sd=sd, parameter_units={q.name: q.unit for q in params},
        fixed_parameters=fixed, n_values=m_used, n_parameters=len(active),
        rms_residual=float(math.sqrt(rss / m_used)), condition_number=cond,
        min_sensitivity_pd=sens, identifiable=True, identifiability=decision,
        converged=converged, iterations=it,
        status="CONVERGED" if converged else "MAX_ITERATIONS", residuals=rows, near_not_fitted=near,
        lateral_deg=measurements.lateral_deg, vertical_deg=measurements.vertical_deg,
        recession_mm=r_mm, notes=notes, wall_time_s=time.perf_counter() - t0)
    return fit, path, pm, act, tone, tone_source, muscle, t0


def _describe(params, x) -> str:
    return ", ".join(f"{q.name} {v * q.scale:.4g} {q.unit}" for q, v in zip(params, x))


def fit_measurements(measurements, kind: str = "exo", *, patient=None,
                     options: ModelOptions | None = None, **option_keywords) -> MeasurementFit:
    """Fit the options' ``pathology`` (comitant | overacting | paretic) to every distance
    position of ``measurements`` (a :class:`~pineye.surgery.measurements.Measurements`, a
    CSV/JSON file path, or a list of records), as the module docstring states. ``options``:
    the model's :class:`~pineye.options.ModelOptions`; its fields may also be given as
    keywords (pathology, pulleys, alpha, tone, calibration, solver, force_law, objective,
    paths), which override it."""
    return _fit_field(measurements, kind, model_options(options, **option_keywords),
                      patient)[0]


@dataclass(frozen=True)
class MeasuredPlan(PlanResult):
    """A plan for the pathology fitted to a measured field (:func:`plan_measured`):
    ``fit``, the :class:`MeasurementFit`, and ``plan``, the
    :class:`~pineye.surgery.results.Plan` on it (its ``deviation_pd`` is the measured
    primary one). ``to_dict``: the plan's fields and ``measurement_fit``, the fit's. One of
    the family of plan results (:class:`~pineye.surgery.results.PlanResult`): the family's
    names (``residual``, ``doses``, ``options``, ...) and the plan's ``steps`` are its
    plan's."""

    fit: MeasurementFit
    plan: object  # pineye.surgery.results.Plan

    def record_items(self) -> dict:
        return {**self.plan.record_items(), "measurement_fit": self.fit}

    @property
    def options(self):
        """The plan's :class:`~pineye.options.ModelOptions` (its solver included)."""
        return self.plan.options

    def __getattr__(self, name):  # only for names not found on the instance
        if name in PLAN_RESULT_NAMES or name == "steps":
            return getattr(self.plan, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


def plan_measured(measurements, kind: str = "exo", *, muscle: str | None = None,
                  patient=None, cap_mm: float | None = None,
                  options: ModelOptions | None = None, **option_keywords) -> MeasuredPlan:
    """The one-muscle recession plan (as :func:`pineye.surgery.planning.plan`) for the
    pathology fitted to ``measurements`` (file path, Measurements or records) by
    :func:`fit_measurements`; the plan's ``deviation_pd`` is the measured primary one.
    ``options`` and the option keywords as in :func:`fit_measurements`."""
    from .operations import recession_cap_mm
    from . import planning

    opts = model_options(options, **option_keywords)
    f, path, pm, act, tone, tone_source, muscle, t0 = _fit_field(
        measurements, kind, opts, patient, muscle)
    alpha = opts.alpha
    cap = recession_cap_mm(muscle, cap_mm)
    primary = abs(_as_measurements(measurements).primary.horizontal_pd)
    steps = {"pathology": StepInfo(f.iterations, f.wall_time_s)}
    p = planning.plan_for_pathology(pm, act, path, muscle, kind, primary, cap, alpha=alpha,
                                    tone=tone, tone_source=tone_source, steps=steps,
                                    t_start=t0)
    return MeasuredPlan(f, p)
