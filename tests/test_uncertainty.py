"""Dose under uncertainty (pineye.surgery.uncertainty): small draws, one shape for the file."""

import argparse
import math

import numpy as np
import pytest

from pineye.errors import InputError
from pineye.solvers.activation import DEFAULT_ALPHA
from pineye.studies import sensitivity
from pineye.studies.pipeline import planned_recession, with_patient
from pineye.clinical import uncertainty as uncertainty_text
from pineye.surgery import arguments, batch, planning, stepwise, uncertainty

DRAWS, WINDOW = 3, 1.0


@pytest.fixture(scope="module")
def result():
    return uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=WINDOW)


def test_probabilities_are_probabilities(result):
    assert result.n_valid + sum(result.dropped.values()) == DRAWS
    assert [o.recession_mm for o in result.options] == list(
        uncertainty.candidate_doses(result.nominal_option_mm, result.cap_mm, WINDOW))
    for o in result.options:
        assert 0 <= o.p_within_5 <= o.p_within_10 <= 1
        assert o.p_within_10 + o.p_over_10 + o.p_under_10 <= 1 + 1e-12
        assert o.q05_pd <= o.q50_pd <= o.q95_pd
    # more recession, less exo left: the mean outcome falls with the dose
    means = [o.mean_pd for o in result.options]
    assert all(a > b for a, b in zip(means, means[1:]))


def test_nominal_row_is_the_plain_simulate(result):
    # the plan's pathology (comitant by default) in every draw and in the nominal column
    p = planning.plan(25.0, "exo")
    assert result.pathology == p.pathology == "comitant"
    assert result.nominal_option_mm == p.rounded_recession_mm
    assert result.nominal_recession_mm == pytest.approx(p.recession_mm, abs=1e-9)
    for o in (result.options[0], result.option(p.rounded_recession_mm)):
        s = planning.simulate(o.recession_mm, 25.0, "exo")
        assert o.nominal_residual_pd == pytest.approx(s.after.horizontal_pd, abs=1e-5)
    best = result.option(result.best_option_mm)
    assert all(best.p_within_10 >= x.p_within_10 for x in result.options)
    assert result.best_differs == (result.best_option_mm != result.nominal_option_mm)


@pytest.mark.parametrize("pathology", ["overacting", "paretic"])
def test_force_kinds_nominal_row_is_the_plain_simulate(pathology):
    u = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=0.0,
                                     pathology=pathology, gradient=False)
    p = planning.plan(25.0, "exo", pathology=pathology)
    assert u.nominal_option_mm == p.rounded_recession_mm
    assert u.options[0].nominal_residual_pd == pytest.approx(p.rounded_residual.horizontal_pd,
                                                             abs=1e-5)
    assert p.pathology_muscle in u.pathology_detail


def _setting(pathology="comitant", kind="exo", procedure="unilateral"):
    return uncertainty._setting(25.0, kind, None, pathology, procedure, DEFAULT_ALPHA,
                                None, None, None, "active", None)


def test_comitant_refit_reproduces_the_deviation_in_every_draw():
    from pineye.solvers.equilibrium import equilibrium

    st = _setting()
    drawn = uncertainty.draw_eyes(st, 8, seed=2)
    assert drawn.valid.all()
    offsets = np.asarray(drawn.parameter)
    # each draw its own command (the offset itself hardly moves: the eye goes where it is
    # commanded, up to the QP's residual torque)
    assert np.std(np.asarray(drawn.activations), axis=0).max() > 1e-4
    for i in range(8):  # the unoperated eye under its own command: the measured deviation
        eye = batch.patient_at(drawn.sick, i)
        eq = equilibrium(drawn.unoperated_activations[i], eye)
        assert float(eye.side) * float(uncertainty.fick_from_rotation(eq.rotation)[0]) == \
            pytest.approx(st.target_rad, abs=1e-9)
    # the batched fit is the plan's fit (stepwise.explain_deviation) on that drawn eye
    pm = with_patient(st.pm, batch.patient_at(drawn.patients, 3))
    act = stepwise.healthy_activations(pm).activations
    path = stepwise.explain_deviation(pm, act, "LR", "exo", 25.0, "comitant",
                                      alpha=st.alpha, tone=st.tone, solver="proxsuite")
    assert offsets[3] == pytest.approx(path.offset_rad, abs=1e-8)
    assert np.asarray(drawn.activations[3]) == pytest.approx(path.activations, abs=1e-7)
    assert np.asarray(drawn.unoperated_activations[3]) == pytest.approx(
        path.unoperated_activations, abs=1e-7)


ZERO_SD = {p: 0.0 for p in batch.PERTURBED_PARAMETERS}


def test_no_spread_without_sds(result):
    u = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=WINDOW,
                                     sd=ZERO_SD, gradient=False)
    for o in u.options:
        assert o.sd_pd == pytest.approx(0.0, abs=1e-7)
        assert o.mean_pd == pytest.approx(o.nominal_residual_pd, abs=1e-5)
    assert u.recession_sd_sampled_mm == pytest.approx(0.0, abs=1e-7)


def test_nine_gaze_band_shrinks_to_the_table_without_sds():
    from pineye.clinical.ninegaze import nine_gaze

    ng = nine_gaze(25.0, "exo")
    r = ng.operations[0]["amount_mm"]
    band = uncertainty.nine_gaze_band(25.0, "exo", recession_mm=r, draws=DRAWS, seed=1,
                                      sd=ZERO_SD)
    assert [b.position for b in band.rows] == [g.position for g in ng.postop]
    for b, g in zip(band.rows, ng.postop):
        assert b.horizontal_sd_pd == pytest.approx(0.0, abs=1e-7)
        assert b.horizontal_mean_pd == pytest.approx(g.horizontal_pd, abs=1e-4)
        assert b.vertical_mean_pd == pytest.approx(g.vertical_pd, abs=1e-4)
        assert b.torsion_mean_deg == pytest.approx(g.torsion_deg, abs=1e-4)
    spread = uncertainty.nine_gaze_band(25.0, "exo", recession_mm=r, draws=DRAWS, seed=1)
    assert spread.rows[0].horizontal_sd_pd > 0.01  # the primary position: the dose table's spread


def test_same_seed_same_answer(result):
    again = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=WINDOW,
                                         gradient=False)
    assert [o.mean_pd for o in again.options] == [o.mean_pd for o in result.options]
    assert again.gradient == [] and math.isnan(again.recession_sd_gradient_mm)


@pytest.mark.parametrize("kind,pathology", [("exo", "comitant"), ("eso", "comitant"),
                                            ("exo", "overacting")])
def test_implicit_gradient_matches_finite_differences(kind, pathology):
    """dr*/dtheta (one reverse pass) against central differences of the whole pipeline
    (perturbed eye -> activations -> pathology -> r*) at +-1e-3 SD."""
    pm = arguments.resolve_patient(None)
    grad = uncertainty.recession_gradient(pm, kind, 25.0, pathology=pathology)
    eps = 1e-3
    for p in sensitivity.load_parameters():
        if p.name not in ("eye_size", "lr_insertion_ap", "passive_force"):
            continue
        small = sensitivity.SensitivityParameter(**{**p.__dict__, "sd": p.sd * eps})
        r = []
        for sign in (-1, 1):
            eye = with_patient(pm, sensitivity.perturbed(pm.patient, small, sign, kind))
            act = stepwise.healthy_activations(eye).activations
            r.append(planned_recession(eye, act, kind, 25.0, pathology=pathology).recession_mm)
        fd = (r[1] - r[0]) / (2 * eps)
        assert grad[p.name] == pytest.approx(fd, rel=1e-3, abs=1e-4), p.name


#: the study's aligned command vs the plan's own-position fixed point (comitant), PD
SHARE_PD = 0.02


def test_two_muscle_nominal_rows_are_the_plans():
    from pineye.surgery.procedures import plan_bilateral, plan_recess_resect

    b = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=0.5,
                                     procedure="bilateral", gradient=False)
    pb = plan_bilateral(25.0, "exo")
    assert b.nominal_option_mm == pb.doses[0].rounded_mm == pb.doses[1].rounded_mm
    # The study's post-op eye holds the aligned comitant command (cyclovertical share of
    # primary gaze, pineye.model.innervation); the plan's table iterates that share to the
    # eye's own position (the grid dose leaves it off primary): measured 0.006 PD apart
    # (bilateral) and 0.013 PD (recess-resect) at 25 PD, hence SHARE_PD. Not yet one rule:
    # the study does not iterate the share.
    share_pd = SHARE_PD
    assert b.option(b.nominal_option_mm).nominal_residual_pd == pytest.approx(
        pb.rounded_residual.horizontal_pd, abs=share_pd)
    rr = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=0.5,
                                      procedure="recess-resect", gradient=False)
    pr = plan_recess_resect(25.0, "exo")
    assert (rr.nominal_option_mm, rr.resection_mm) == (pr.doses[0].rounded_mm,
                                                       pr.doses[1].rounded_mm)
    assert rr.option(rr.nominal_option_mm).nominal_residual_pd == pytest.approx(
        pr.rounded_residual.horizontal_pd, abs=share_pd)
    for u in (b, rr):
        means = [o.mean_pd for o in u.options]
        assert all(x > y for x, y in zip(means, means[1:]))
    assert "bilateral" in uncertainty_text.format_uncertainty(b)
    assert "resection" in uncertainty_text.format_uncertainty(rr)


@pytest.mark.parametrize("kw,expected", [
    (dict(draws=0), "draws must be an integer between 1 and"),
    (dict(draws=2.5), "draws must be an integer between 1 and"),
    (dict(seed=-1), "seed must be a non-negative integer"),
    (dict(window_mm=-1.0), "the dose window \\(mm\\) must be >= 0 mm"),
    (dict(deviation_pd=-3.0), "deviation must be a positive number")])
def test_bad_input_is_named(kw, expected):
    args = {"deviation_pd": 25.0, "draws": DRAWS, **kw}
    with pytest.raises(InputError, match=expected):
        uncertainty.dose_uncertainty(args.pop("deviation_pd"), "exo", **args)


def test_candidate_doses():
    assert list(uncertainty.candidate_doses(9.5, 10.0, 1.0)) == [8.5, 9.0, 9.5, 10.0]
    assert list(uncertainty.candidate_doses(1.0, 10.0, 1.0)) == [0.5, 1.0, 1.5, 2.0]
    assert len(uncertainty.candidate_doses(5.0, 10.0, None)) == 20


def test_text_and_plot(result, tmp_path):
    text = uncertainty_text.format_uncertainty(result)
    assert "P<=10PD" in text and "<- nominal" in text and f"{DRAWS} drawn eyes" in text
    path = uncertainty_text.plot_uncertainty(result, tmp_path / "p.png")
    assert path.stat().st_size > 1000


def test_bilateral_uncertainty_refuses_a_share(tmp_path):
    from pineye.cli.decide import prepare

    args = argparse.Namespace(plot=None, uncertainty=True, measurements=None, share=0.4,
                              fellow_patient=None, deviation=25.0, kind="exo")
    with pytest.raises(InputError, match="--share"):
        prepare(args)


def test_plot_needs_uncertainty(tmp_path):
    from pineye.cli.decide import prepare

    args = argparse.Namespace(plot=tmp_path / "x.png", uncertainty=False, measurements=None,
                              deviation=25.0, kind="exo")
    with pytest.raises(InputError, match="--uncertainty"):
        prepare(args)


def test_eso_tornado_has_the_gradient_column():
    """The tornado's gradient column for esotropia (the MR's parameters and the comitant
    pathology, as the study's runs): within 10 % of the half swing on the large bars."""
    result = sensitivity.run_sensitivity_study(None, pds=[25], eyes=["emmetropic"], kind="eso",
                                               progress=False, tornado_eye="emmetropic")
    assert all(b.gradient_mm is not None for b in result.tornado)
    large = [b for b in result.tornado if b.swing_mm > 0.1]
    assert large
    for b in large:
        half = 0.5 * (b.high_delta_mm - b.low_delta_mm)
        assert b.gradient_mm == pytest.approx(half, rel=0.1), b.parameter


def test_simulated_doses_are_the_shown_ones_padded_to_whole_blocks():
    shown = uncertainty.candidate_doses(9.5, 10.0, 1.0)
    padded = uncertainty.simulated_doses(shown, 10.0, 1.0)
    # the default window (2.5 mm) holds 11 grid doses: every window is simulated in blocks
    # of that shape, so one compiled program serves them all
    assert uncertainty.dose_block(10.0) == 11
    assert list(padded) == [8.5, 9.0, 9.5, 10.0] + [10.0] * 7
    assert len(uncertainty.simulated_doses(uncertainty.candidate_doses(5.0, 10.0, 0.0),
                                           10.0, 0.0)) == 11
    assert len(uncertainty.simulated_doses(uncertainty.candidate_doses(5.0, 10.0, 4.0),
                                           10.0, 4.0)) == 22  # 17 doses: two blocks
    every = uncertainty.candidate_doses(5.0, 10.0, None)
    assert every.size == 20
    padded = uncertainty.simulated_doses(every, 10.0, None)
    assert list(padded) == list(every) + [10.0] * 2
    # never a block larger than the grid holds up to the cap
    assert uncertainty.dose_block(2.0) == 4
    assert len(uncertainty.simulated_doses(uncertainty.candidate_doses(1.0, 2.0, 2.5),
                                           2.0, 2.5)) == 4


def test_window_rows_are_the_rows_of_every_dose(result):
    """Simulating only the window's doses (padded) gives the rows that simulating every grid
    dose gives, and the same sampled r* (each draw's fit started elsewhere)."""
    every = uncertainty.dose_uncertainty(25.0, "exo", draws=DRAWS, seed=1, window_mm=None,
                                         gradient=False)
    assert len(every.options) > len(result.options)
    for o in result.options:
        e = every.option(o.recession_mm)
        for name in ("mean_pd", "sd_pd", "q05_pd", "q95_pd", "nominal_residual_pd"):
            assert getattr(o, name) == pytest.approx(getattr(e, name), abs=1e-5), name
        assert (o.p_within_5, o.p_within_10, o.n_no_equilibrium) == (
            e.p_within_5, e.p_within_10, e.n_no_equilibrium)
    assert result.recession_mean_sampled_mm == pytest.approx(every.recession_mean_sampled_mm,
                                                             abs=1e-6)
    assert result.recession_sd_sampled_mm == pytest.approx(every.recession_sd_sampled_mm,
                                                           abs=1e-6)
