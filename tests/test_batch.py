"""Batched planning (pineye.surgery.batch) and the gradient-free baseline (pineye.surgery.baseline).

Small on purpose: one 3-patient cohort (its vmapped functions compile once for n = 3, a
shape tests/test_bench.py reuses) and one baseline deviation."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pineye.surgery import arguments, baseline, batch, calibrations, planning, stepwise
from pineye.errors import InputError, NoSolutionError, PineyeError, Status
from pineye.solving import TOLERANCES

N = 3


@pytest.fixture(scope="module")
def pm():
    return arguments.resolve_patient(None)


@pytest.fixture(scope="module")
def cohort(pm):
    return batch.virtual_patients(pm.patient, N, seed=3)


@pytest.fixture(scope="module")
def batch_plan(cohort):
    return batch.plan_cohort(cohort)


def test_batched_plan_equals_single_plans(pm, cohort, batch_plan):
    assert batch_plan.converged.all()
    for i in range(N):
        # the batch pipeline explains the deviation as the seed paper did: an overacting LR
        single = planning.plan(float(cohort.deviations_pd[i]), "exo", pathology="overacting",
                               patient=dataclasses.replace(pm, patient=batch.patient_at(
                                   cohort.patients, i)))
        assert batch_plan.recession_mm[i] == pytest.approx(single.recession_mm, abs=1e-6)
        assert batch_plan.force_ratio[i] == pytest.approx(single.force_ratio, rel=1e-6)
        assert batch_plan.recession_chord_mm[i] == pytest.approx(single.recession_chord_mm,
                                                                 abs=1e-6)
        assert batch_plan.residual_pd[i] == pytest.approx(single.residual.horizontal_pd,
                                                          abs=1e-6)
        np.testing.assert_allclose(batch_plan.activations[i],
                                   list(single.healthy_activations.values()), atol=1e-8)


def test_patients_differ_and_plans_follow(cohort, batch_plan):
    # Perturbed eyes are different eyes: different deviations and forces, different plans.
    assert np.ptp(batch_plan.recession_mm) > 0.1
    assert np.all(batch_plan.force_ratio > 1.0)  # exotropia: a stronger LR explains it
    assert np.all(np.abs(batch_plan.residual_pd) < 0.05)
    assert np.all((cohort.deviations_pd >= 15) & (cohort.deviations_pd <= 35))


def test_batched_qp_equals_proxsuite_loop(cohort):
    tone = calibrations.default_tone()
    a_b, ok_b, it_b, _ = batch.batch_activations(cohort.patients, tone=tone, qp="batched")
    a_l, ok_l, it_l, _ = batch.batch_activations(cohort.patients, tone=tone, qp="loop")
    assert ok_b.all() and ok_l.all()
    assert np.all(it_l > 0)  # the loop really ran proxsuite
    np.testing.assert_allclose(a_b, a_l, atol=1e-8)
    assert np.all((a_b > 0) & (a_b < 1))


def test_perturbations_follow_the_sensitivity_rules(pm):
    base = pm.patient
    sd = batch.default_sd()
    deltas = np.zeros((2, len(batch.PERTURBED_PARAMETERS)))
    deltas[1] = [sd[p] for p in batch.PERTURBED_PARAMETERS]  # every parameter at +1 SD
    lr, mr = batch.muscle_mask("LR"), batch.muscle_mask("MR")
    out = batch._perturbed_batch(base, jnp.asarray(deltas), lr, mr)
    same, plus = batch.patient_at(out, 0), batch.patient_at(out, 1)
    base = jax.tree.map(np.asarray, base)
    plus = jax.tree.map(np.asarray, plus)
    np.testing.assert_allclose(same.insertion, base.insertion, atol=1e-15)
    np.testing.assert_allclose(plus.semi_axes, np.asarray(base.semi_axes) * 1.04)
    np.testing.assert_allclose(plus.pulley[0, 1], base.pulley[0, 1] + 2.0e-3)
    np.testing.assert_allclose(plus.pulley[1:], base.pulley[1:])
    np.testing.assert_allclose(plus.tendon_slack_length[0], base.tendon_slack_length[0] * 1.05)
    np.testing.assert_allclose(plus.tendon_slack_length[1:], base.tendon_slack_length[1:])
    np.testing.assert_allclose(plus.passive_scale, base.passive_scale * 1.15)
    np.testing.assert_allclose(plus.f_max[1], base.f_max[1] * 1.15)
    np.testing.assert_allclose(plus.f_max[[0, 2, 3, 4, 5]], base.f_max[[0, 2, 3, 4, 5]])
    # The LR insertion moved 0.8 mm back along the (scaled) sclera; the others only scaled.
    arc = 0.8e-3
    chord = np.linalg.norm(np.asarray(plus.insertion[0]) - 1.04 * np.asarray(base.insertion[0]))
    assert chord == pytest.approx(2 * 12e-3 * 1.04 * math.sin(arc / (2 * 12e-3 * 1.04)), rel=1e-3)
    assert plus.insertion[0, 0] < 1.04 * base.insertion[0, 0]  # posterior
    np.testing.assert_allclose(plus.insertion[1:], 1.04 * np.asarray(base.insertion[1:]))
    assert batch.physical_patients(out).all()


def test_unphysical_patient_is_flagged(pm):
    bad = batch.stack_patients([pm.patient, pm.patient.replace(
        tendon_slack_length=pm.patient.tendon_slack_length * 3.0)])
    np.testing.assert_array_equal(batch.physical_patients(bad), [True, False])


@pytest.mark.parametrize("kwargs, message", [
    (dict(n=0), "at least one"),
    (dict(n=2, kind="up"), "kind"),
    (dict(n=2, deviation_range_pd=(20, 120)), "deviation range"),
])
def test_bad_cohort_input(pm, kwargs, message):
    n = kwargs.pop("n")
    with pytest.raises(batch.PineyeError, match=message):
        batch.virtual_patients(pm.patient, n, **kwargs)


def test_bad_batch_input(cohort):
    with pytest.raises(batch.PineyeError, match="one deviation per patient"):
        batch.plan_batch(cohort.patients, [20.0, 25.0])
    with pytest.raises(batch.PineyeError, match="finite PD"):
        batch.plan_batch(cohort.patients, [20.0, float("nan"), 25.0])
    with pytest.raises(batch.PineyeError, match="qp must be"):
        batch.plan_batch(cohort.patients, cohort.deviations_pd, qp="magic")


def test_baseline_reaches_the_gradient_plan(pm):
    pd = 25.0
    grad = planning.plan(pd, "exo", pathology="overacting")  # the baseline's pathology
    free = baseline.baseline_plan(pd, "exo")
    assert free.recession_mm == pytest.approx(grad.recession_mm, abs=1e-3)
    assert free.force_ratio == pytest.approx(grad.force_ratio, rel=1e-6)
    assert free.stable
    # Work is counted: each hybr solve costs several evaluations (>= 4 for 3 unknowns with a
    # forward-difference Jacobian), and the bracket + brentq need several solves.
    assert free.pathology_equilibrium_solves >= 4
    assert free.pathology_torque_evaluations >= 4 * free.pathology_equilibrium_solves
    assert free.recession_torque_evaluations >= 3
    # Each of its solves is one of the protocol's: CONVERGED, the residual in its own unit
    assert free.pathology.status_of() == Status.CONVERGED
    assert free.pathology.force_ratio == free.force_ratio
    assert free.pathology.residual_rad <= TOLERANCES.force_ratio_rad
    assert free.recession.status_of() == Status.CONVERGED
    assert free.recession.recession_m == pytest.approx(free.recession_mm * 1e-3, rel=1e-15)
    assert 0 <= free.recession.residual_nm < 1e-6  # |tau_net(I)| N·m minimised, not zero
    work = baseline.gradient_pipeline_work(
        pm.patient, jnp.asarray(list(grad.healthy_activations.values())), batch.muscle_mask("LR"),
        math.atan(pd / 100.0), grad.steps["recession"].iterations)
    assert work.force_ratio == pytest.approx(grad.force_ratio, rel=1e-12)
    assert work.pathology_iterations == grad.steps["pathology"].iterations
    assert work.equilibrium_newton_iterations >= work.pathology_iterations
    assert work.torque_passes > 0


def test_baseline_solves_report_their_status(pm):
    # hybr on a non-finite torque: DIVERGED, returned; a target no force ratio up to the
    # range's top explains (an esotropia asked of the LR: a stronger LR only abducts):
    # AT_BOUND, raised with the solve's name
    a = jnp.asarray(stepwise.healthy_activations(pm).activations)
    eq = baseline.equilibrium_without_gradients(jnp.full(6, jnp.nan), pm.patient)
    assert eq.status_of() == Status.DIVERGED
    ok = baseline.equilibrium_without_gradients(a, pm.patient)
    assert ok.status_of() == Status.CONVERGED and ok.residual_nm <= TOLERANCES.torque_nm
    with pytest.raises(NoSolutionError, match="no force ratio up to 4 explains 20.3 PD") as err:
        baseline.fit_force_ratio_without_gradients(a, pm.patient, batch.muscle_mask("LR"),
                                                   0.2, -1.0, 20.3)
    assert err.value.status == Status.AT_BOUND and err.value.solver == "baseline_force_ratio"


def test_baseline_rejects_bad_input():
    with pytest.raises(InputError, match="deviation must be a positive number"):
        baseline.baseline_plan(-5.0, "exo")
