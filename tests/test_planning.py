"""The surgical plan: activation -> pathology -> recession, what-if, caps, bad input."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pineye.surgery.pathology import fit_force_ratio, horizontal_deviation, with_force_ratio
from pineye.surgery.planning import plan, simulate
from pineye.surgery.recession import primary_torque_after, recessed
from pineye.solvers.equilibrium import equilibrium
from pineye.errors import NoSolutionError, PineyeError, Status

LR, MR = jnp.eye(6)[0], jnp.eye(6)[1]


@pytest.fixture(scope="module")
def plans():
    return {pd: plan(pd, "exo") for pd in (15, 20, 25, 30, 35)}


def test_plan_then_simulate_leaves_nothing(plans):
    for pd in (15, 20, 25):
        p = plans[pd]
        s = simulate(p.recession_mm, pd, "exo")
        assert abs(s.after.horizontal_pd) < 0.05
        assert s.before.horizontal_pd == pytest.approx(pd, abs=1e-6)
        assert abs(p.residual.horizontal_pd) < 0.05


def test_rounded_value_is_on_the_grid_and_its_residual_is_simulated(plans):
    p = plans[20]
    assert p.rounded_recession_mm % 0.5 == 0
    assert abs(p.rounded_recession_mm - p.recession_mm) <= 0.25
    s = simulate(p.rounded_recession_mm, 20, "exo")
    assert s.after.horizontal_pd == pytest.approx(p.rounded_residual.horizontal_pd, abs=1e-9)


def test_recession_grows_with_deviation(plans):
    r = [plans[pd].recession_mm for pd in sorted(plans)]
    assert all(b > a for a, b in zip(r, r[1:]))
    # the comitant (default) pathology: the innervation offset is the deviation, no muscle's
    # strength changes; the overacting one: a stronger LR for a larger deviation
    offsets = [plans[pd].innervation_offset_deg for pd in sorted(plans)]
    assert all(b > a > 0 for a, b in zip(offsets, offsets[1:]))
    assert all(plans[pd].force_ratio == 1.0 for pd in plans)
    ratios = [plan(pd, "exo", pathology="overacting").force_ratio for pd in (15, 25)]
    assert 1.0 < ratios[0] < ratios[1]


def test_cap_is_honoured(plans):
    big = plans[35]
    assert big.recession_mm > 10 and big.exceeds_cap
    assert big.rounded_recession_mm <= big.cap_mm
    assert big.residual_at_cap.horizontal_pd > 0.5  # under-corrected at the cap
    assert "two-muscle" in big.advice
    relaxed = plan(35, "exo", cap_mm=12)
    assert not relaxed.exceeds_cap and relaxed.residual_at_cap is None
    with pytest.raises(PineyeError, match="exceeds the 10 mm safety cap"):
        simulate(11, 35, "exo")


def test_esotropia_on_mr():
    p = plan(15, "eso")
    assert p.muscle == "MR" and p.kind == "eso"
    assert p.recession_mm > 0
    s = simulate(p.recession_mm, 15, "eso", cap_mm=10)
    assert s.before.horizontal_pd == pytest.approx(-15, abs=1e-6)
    assert abs(s.after.horizontal_pd) < 0.05


def test_plan_is_json(plans):
    d = json.loads(plans[25].to_json())
    assert d["muscle"] == "LR" and d["rounded_recession_mm"] in (9.0, 9.5)
    steps = {"activation", "pathology", "recession", "simulation"}
    assert steps <= set(d["steps"]) <= steps | {"program"}  # program: the compiled planner
    assert "NaN" not in plans[25].to_json()


def test_pathology_slope_matches_finite_differences(patient, healthy_activations):
    """dD/dk, the derivative the pathology Newton uses, against central differences."""
    def D(k):
        p = with_force_ratio(patient, LR, k)
        return horizontal_deviation(equilibrium(healthy_activations, p).rotation, p)

    Dj = jax.jit(D)
    dD = jax.jit(jax.grad(D))
    for k in (1.3, 2.0):
        h = 1e-6
        fd = (float(Dj(k + h)) - float(Dj(k - h))) / (2 * h)
        assert float(dD(k)) == pytest.approx(fd, rel=1e-6)


def test_recession_gradient_matches_finite_differences(patient, healthy_activations):
    sick = with_force_ratio(patient, LR, 2.0)
    f = jax.jit(lambda r: primary_torque_after(sick, healthy_activations, LR, r))
    jac = jax.jit(jax.jacfwd(lambda r: primary_torque_after(sick, healthy_activations, LR, r)))
    for r in (2e-3, 8e-3):
        h = 1e-7
        fd = (np.asarray(f(r + h)) - np.asarray(f(r - h))) / (2 * h)
        assert np.allclose(np.asarray(jac(r)), fd, rtol=1e-6, atol=1e-12)


def test_recession_moves_insertion_back_along_the_sclera(patient):
    after = recessed(patient, LR, 5e-3)
    old, new = np.asarray(patient.insertion[0]), np.asarray(after.insertion[0])
    assert np.linalg.norm(new) == pytest.approx(12e-3, abs=1e-15)
    assert math.acos(np.dot(old, new) / 144e-6) * 12e-3 == pytest.approx(5e-3, rel=1e-12)
    assert new[0] < old[0]  # moved posteriorly
    assert np.array_equal(np.asarray(after.insertion[1:]), np.asarray(patient.insertion[1:]))


@pytest.mark.parametrize("kwargs,match", [
    (dict(deviation_pd=-10), "positive"),
    (dict(deviation_pd=0), "positive"),
    (dict(deviation_pd=500), "beyond"),
    (dict(deviation_pd=float("nan")), "finite"),
    (dict(deviation_pd="abc"), "number"),
    (dict(deviation_pd=20, kind="up"), "kind"),
    (dict(deviation_pd=20, muscle="XX"), "unknown muscle"),
    (dict(deviation_pd=20, muscle="MR"), "would not correct"),
    (dict(deviation_pd=20, cap_mm=-1), "cap"),
    # under the LTI law even a complete MR palsy explains at most ~58 PD of exotropia (the
    # Hill law's overacting LR ran out at 80 PD; under LTI it explains 80 PD with k = 2.11)
    (dict(deviation_pd=80, pathology="paretic"), "largest it explains"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    with pytest.raises(PineyeError, match=match):
        plan(**kwargs)


def test_unreadable_patient_file(tmp_path):
    bad = tmp_path / "p.urdf"
    bad.write_text("<robot>")
    with pytest.raises(ValueError, match="not well-formed"):
        plan(20, "exo", patient=bad)


_fit = jax.jit(fit_force_ratio)


@settings(deadline=None, max_examples=25, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(pd=st.floats(min_value=0.5, max_value=60.0),
       kind=st.sampled_from(["exo", "eso"]),
       f_scale=st.floats(min_value=0.85, max_value=1.15),
       passive=st.floats(min_value=0.85, max_value=1.15),
       size=st.floats(min_value=0.96, max_value=1.04))
def test_any_deviation_and_patient_gives_a_plan_or_a_clear_error(patient_model, pd, kind,
                                                                  f_scale, passive, size):
    """Virtual patients (+-15 % forces and passive scale, +-4 % globe) never give NaN."""
    import dataclasses

    p = patient_model.patient
    p = p.replace(f_max=p.f_max * f_scale, passive_scale=p.passive_scale * passive,
                  semi_axes=p.semi_axes * size, insertion=p.insertion * size)
    pm = dataclasses.replace(patient_model, patient=p)
    try:
        result = plan(pd, kind, patient=pm, cap_mm=20)
    except NoSolutionError as exc:
        # Only a large deviation may lack an answer (the unperturbed eye explains ~47 PD),
        # and only for a stated reason, with the limit reached.
        assert pd > 30 and exc.status == Status.AT_BOUND, exc
        assert exc.solver in ("force_ratio", "recession"), exc
        assert exc.bound is not None
        return
    text = result.to_json()
    assert "NaN" not in text and "Infinity" not in text
    assert 0 < result.recession_mm < 20
    assert abs(result.residual.horizontal_pd) < 0.05


@pytest.mark.parametrize("variant", ["emmetropic", "myopic_-3D", "myopic_-6D", "myopic_-9D"])
def test_plan_runs_on_every_shipped_variant(variant):
    from pineye.model.patient import SHIPPED_PATIENTS_DIR

    path = SHIPPED_PATIENTS_DIR / f"{variant}.urdf"
    p = plan(25, "exo", patient=path, cap_mm=12)
    assert p.patient == str(path) and 8 < p.recession_mm < 12
    assert abs(p.residual.horizontal_pd) < 0.05
    s = simulate(p.recession_mm, 25, "exo", patient=path, cap_mm=12)
    assert abs(s.after.horizontal_pd) < 0.05


def test_closed_form_pathology_slope_equals_autodiff_through_the_equilibrium(patient,
                                                                              healthy_activations):
    """dD/dk by the implicit function theorem with the closed-form dD/ddelta
    (solvers.equilibrium.deviation_derivative, deviation_gradient: the row fit_gaze's Newton
    system uses) against forward-mode differentiation through equilibrium's implicit
    tangent."""
    from pineye.solvers.equilibrium import deviation_derivative

    for k in (1.0, 2.3):
        def D(ratio):
            p = with_force_ratio(patient, LR, ratio)
            return horizontal_deviation(equilibrium(healthy_activations, p).rotation, p)

        _, autodiff = jax.jvp(D, (jnp.asarray(k),), (jnp.asarray(1.0),))
        eq = equilibrium(healthy_activations, with_force_ratio(patient, LR, k))
        closed = deviation_derivative(eq, healthy_activations,
                                      lambda r: with_force_ratio(patient, LR, r),
                                      jnp.asarray(k), patient.side)
        assert float(closed) == pytest.approx(float(autodiff), rel=1e-10)


@pytest.mark.parametrize("kind,deviation_pd,pathology,side", [
    ("exo", 30.0, "comitant", "right"), ("eso", 45.0, "comitant", "right"),
    ("exo", 30.0, "comitant", "left"), ("exo", 40.0, "paretic", "right")])
def test_dose_response_check_by_the_plan_program_is_the_host_pipelines(
        kind, deviation_pd, pathology, side, patient_model, tmp_path):
    """A plan beyond the cap checks that one more PD keeps some deviation after its r*: the
    compiled plan program's what-if gives the host pipeline's Deviation (and its sign)."""
    from pineye.model import variants
    from pineye.model.patient import load_patient
    from pineye.surgery import planning
    from pineye.surgery.stepwise import (MUSCLE_MASKS, explain_deviation, healthy_activations,
                                         simulate_recessions)

    if side == "right":
        pm = patient_model
    else:
        path = tmp_path / "left.urdf"
        variants.write_patient_file(variants.generate_patient(0.0, side="left"), path)
        pm = load_patient(path)
    result = plan(deviation_pd, kind, patient=pm, pathology=pathology)
    assert result.exceeds_cap and result.side == side
    d2 = deviation_pd + planning.DOSE_RESPONSE_STEP_PD
    compiled = planning.dose_response_after(pm, None, result, d2, pathology,
                                            alpha=result.alpha, tone=result.tone,
                                            solver="proxsuite")
    act = healthy_activations(pm, alpha=result.alpha, tone=result.tone)
    path2 = explain_deviation(pm, act.activations, result.muscle, kind, d2, pathology,
                              alpha=result.alpha, tone=result.tone, solver="proxsuite")
    host = simulate_recessions(pm, path2.activations, MUSCLE_MASKS[result.muscle],
                               path2.force_ratio, [result.recession_mm] * 3,
                               path2.pathology_mask)[0]
    assert compiled.horizontal_pd == pytest.approx(host.horizontal_pd, abs=1e-6)
    assert compiled.vertical_pd == pytest.approx(host.vertical_pd, abs=1e-6)
    sign = 1.0 if kind == "exo" else -1.0
    assert sign * compiled.horizontal_pd > 0  # the recession still grows with the deviation
