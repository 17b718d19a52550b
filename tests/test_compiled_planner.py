"""The compiled planner and the solver protocol: the JAX activation QP agrees with proxsuite
to 1e-8 on every activation (across the field of gaze, the patients, both eyes and both
objectives); the one-program plan agrees with the host pipeline (proxsuite) on every number;
every solve reports a Status; the options object has one set of defaults."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pineye.errors import InputError, NoSolutionError, Status
from pineye.model.objective import with_objective
from pineye.model.patient import (DEFAULT_PATIENT_FILE, load_patient, load_patient_text,
                                  mirrored, parse_patient_xml, to_urdf)
from pineye.options import DEFAULT_OPTIONS, ModelOptions, model_options
from pineye.solvers.activation import DEFAULT_TONE, activations_holding_gaze
from pineye.solvers.boxqp import gaze_activations
from pineye.solving import SolverResult
from pineye.solvers.versions import listing_rotation_array
from pineye.surgery import arguments, calibrations, planning, results, stepwise
from pineye.surgery.operations import recession_cap_mm
from pineye.surgery.pathology import DEFAULT_PATHOLOGY

FIELD_DEG = np.linspace(-30.0, 30.0, 5)  # 5 x 5 gazes over the +-30 deg field


@jax.jit
def _field_activations(patient, tone):
    """The JAX QP's activations and KKT test at every gaze of the field (one program)."""
    h, v = np.meshgrid(np.radians(FIELD_DEG), np.radians(FIELD_DEG))

    def one(a, e):
        _, _, x, ok, _ = gaze_activations(patient, 1e-3, tone,
                                          listing_rotation_array(a, e, patient.side))
        return x, ok

    return jax.vmap(one)(jnp.asarray(h.ravel()), jnp.asarray(v.ravel()))


def _eyes():
    right = load_patient()
    left = load_patient_text(to_urdf(mirrored(parse_patient_xml(
        DEFAULT_PATIENT_FILE.read_text()))))
    myopic = load_patient(DEFAULT_PATIENT_FILE.parent / "myopic_-9D.urdf")
    return {"right": right, "left": left, "myopic -9 D": myopic}


@pytest.mark.parametrize("objective", ["activation", "recruitment"])
def test_jax_qp_agrees_with_proxsuite_on_every_activation(objective):
    """Where the JAX QP passes its KKT test it is proxsuite's answer to 1e-8 on every
    activation; where it fails (a corner of the field whose active set the fixed number of
    active-set steps does not reach) it says so, and the planners fall back to proxsuite.
    Primary gaze, where every plan starts, passes for every eye."""
    worst, failed = 0.0, []
    h, v = np.meshgrid(np.radians(FIELD_DEG), np.radians(FIELD_DEG))
    for name, pm in _eyes().items():
        patient = with_objective(pm.patient, objective)
        x, ok = jax.device_get(_field_activations(patient, DEFAULT_TONE))
        assert ok[len(ok) // 2], (name, objective, "primary gaze failed its KKT test in JAX")
        for k, (a, e) in enumerate(zip(h.ravel(), v.ravel())):
            R = listing_rotation_array(a, e, patient.side)
            ref = activations_holding_gaze(R, patient, tone=DEFAULT_TONE).activations
            if ok[k]:
                worst = max(worst, float(np.max(np.abs(x[k] - ref))))
                assert np.max(np.abs(x[k] - ref)) <= 1e-8, (name, objective, a, e, x[k], ref)
            else:
                failed.append((name, float(np.degrees(a)), float(np.degrees(e))))
    assert worst <= 1e-8
    assert len(failed) <= 3, failed  # the field's corners at most


def _reference(d, kind, pathology, pm):
    muscle = arguments.KINDS[kind]
    tone, source = calibrations.resolve_tone()
    return planning.plan_reference(pm, muscle, kind, float(d), recession_cap_mm(muscle),
                                   pathology, alpha=1e-3, tone=tone, tone_source=source)


def _numbers(plan):
    out = {}

    def walk(key, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{key}.{k}", v)
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                walk(f"{key}[{i}]", v)
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = value

    walk("", plan.to_dict())
    return {k: v for k, v in out.items() if "steps" not in k and "wall_time" not in k}


@pytest.mark.parametrize("d,kind,pathology,eye", [
    (25.0, "exo", "comitant", "right"), (15.0, "eso", "comitant", "left"),
    (35.0, "exo", "overacting", "right"), (20.0, "eso", "paretic", "left")])
def test_compiled_plan_agrees_with_the_host_pipeline(d, kind, pathology, eye):
    pm = _eyes()[eye]
    compiled = planning.plan(d, kind, patient=pm, pathology=pathology)
    assert "program" in compiled.steps  # the compiled planner answered, not the fallback
    reference = _reference(d, kind, pathology, pm)
    a, b = _numbers(compiled), _numbers(reference)
    assert a.keys() == b.keys()
    for key in a:
        assert abs(a[key] - b[key]) <= 1e-7, (key, a[key], b[key])
    assert compiled.advice == reference.advice


@pytest.mark.parametrize("r,d,kind,eye", [(9.5, 25.0, "exo", "right"),
                                           (5.0, 15.0, "eso", "left")])
def test_compiled_simulate_agrees_with_the_host_pipeline(r, d, kind, eye):
    """simulate() through the compiled program: 'before' is the unoperated comitant eye
    under its own command (the measured deviation), 'after' the eye under the aligned
    command (horizontal recti of gaze + offset, cyclovertical muscles of primary gaze:
    pineye.model.innervation), both as the host pipeline computes them."""
    pm = _eyes()[eye]
    muscle = arguments.KINDS[kind]
    tone, _ = calibrations.resolve_tone()
    sim = planning.simulate(r, d, kind, patient=pm)
    act = stepwise.healthy_activations(pm, alpha=1e-3, tone=tone, solver="proxsuite")
    path = stepwise.explain_deviation(pm, act.activations, muscle, kind, d, "comitant",
                                      alpha=1e-3, tone=tone, solver="proxsuite")
    mask = stepwise.MUSCLE_MASKS[muscle]
    after = stepwise.simulate_recessions(pm, path.activations, mask, 1.0, [r] * 3,
                                         path.pathology_mask)[0]
    before = stepwise.simulate_recessions(pm, path.unoperated_activations, mask, 1.0,
                                          [0.0] * 3, path.pathology_mask)[0]
    for got, want in ((sim.before, before), (sim.after, after)):
        for f in ("horizontal_pd", "vertical_pd", "torsion_deg"):
            assert abs(getattr(got, f) - getattr(want, f)) <= 1e-7, (f, got, want)
    sign = 1.0 if kind == "exo" else -1.0
    assert sim.before.horizontal_pd == pytest.approx(sign * d, abs=1e-6)
    # the aligned command: the unoperated eye's horizontal recti, primary gaze's others
    cv = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(path.activations * (1 - cv),
                               path.unoperated_activations * (1 - cv), atol=0)
    np.testing.assert_allclose(path.activations * cv, np.asarray(act.activations) * cv,
                               atol=0)
    assert np.max(np.abs(path.activations - path.unoperated_activations)) > 1e-4


def test_no_solution_carries_the_status_of_the_solve():
    with pytest.raises(NoSolutionError, match="no MR force between") as err:
        planning.plan(80.0, "exo", pathology="paretic")
    assert err.value.status == Status.AT_BOUND and err.value.solver == "force_ratio"
    assert err.value.reason == "force_ratio_at_bound"


def test_every_solve_returns_a_solver_result(patient, healthy_activations):
    from pineye.solvers.equilibrium import equilibrium
    from pineye.surgery.kernels import jit_fit_force_ratio, jit_fit_recession

    eq = equilibrium(healthy_activations, patient)
    mask = stepwise.MUSCLE_MASKS["LR"]
    fit = jit_fit_force_ratio(patient, healthy_activations, mask, jnp.asarray(0.2), (0.25, 4.0))
    rec = jit_fit_recession(patient, healthy_activations, mask)
    for result in (eq, fit, rec):
        assert isinstance(result, SolverResult)
        assert int(result.iterations) >= 0 and float(result.residual) >= 0.0
    assert eq.status_of() == Status.CONVERGED and fit.status_of() == Status.CONVERGED
    # the healthy eye needs no recession: r* is pinned at the search range's lower end
    assert rec.status_of() == Status.AT_BOUND and float(rec.value) == 0.0
    assert eq.rotation is eq.value and fit.force_ratio is fit.value
    assert rec.recession_m is rec.value


def test_options_have_one_set_of_defaults():
    assert ModelOptions().pathology == DEFAULT_PATHOLOGY
    fields = {f.name: f.default for f in dataclasses.fields(results.Plan)}
    assert fields["pathology"] == DEFAULT_PATHOLOGY
    assert {f.name: f.default for f in dataclasses.fields(results.Simulation)}[
        "pathology"] == DEFAULT_PATHOLOGY
    assert hash(ModelOptions()) == hash(DEFAULT_OPTIONS)
    assert model_options(None, pathology="paretic") == ModelOptions(pathology="paretic")
    with pytest.raises(InputError, match="pathology must be one of"):
        ModelOptions(pathology="overactive")
    with pytest.raises(InputError, match="unknown option"):
        model_options(None, pulley="fixed")
    with pytest.raises(InputError, match="tone or a calibration file, not both"):
        ModelOptions(tone=0.1, calibration="x.json")
    with pytest.raises(InputError, match="alpha"):
        ModelOptions(alpha=-1.0)
