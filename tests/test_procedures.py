"""Two-muscle procedures: resection model, bilateral recession, recess-resect, caps."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from pineye import cli
from pineye.cli.common import add_pathology_flags
from pineye.surgery.planning import plan
from pineye.model.plant import muscle_state
from pineye.surgery.kernels import resected
from pineye.surgery.operations import default_resection_caps_mm
from pineye.clinical.reports import format_alternatives, format_procedure_plan
from pineye.surgery.procedures import plan_procedure, two_muscle_alternatives
from pineye.errors import InputError, PineyeError

MR = jnp.eye(6)[1]


@pytest.fixture(scope="module")
def plan35():
    return plan(35.0, "exo")  # needs more than the 10 mm LR cap


@pytest.fixture(scope="module")
def alternatives35(plan35):
    return {r.procedure: r for r in two_muscle_alternatives(plan35)}


def test_resection_stretches_the_muscle_and_raises_its_forces(patient, healthy_activations):
    """Resection = the muscle-tendon unit shortened by s at the same insertion: at any gaze
    the fibre is s longer, l -> l + s / l_opt. The MR sits on the ascending limb at primary
    gaze (l < 1), so f_A rises until l reaches 1 (s = (1 - l0) l_opt), and f_P rises
    monotonically: under the Hill law both the passive and the active force must grow with s
    there. Under the LTI law (the default) the active gain is length-independent and the
    stretch adds K s: the tension grows, by K per metre."""
    from pineye.model.forcelaw import lti_parameters, with_force_law

    R = jnp.eye(3)
    lti = with_force_law(patient, "lti")
    t0 = float(muscle_state(R, healthy_activations, lti).tension[1])
    for s_mm in (1.0, 2.0, 4.0):
        t = float(muscle_state(R, healthy_activations, resected(lti, MR, s_mm * 1e-3)).tension[1])
        assert t - t0 == pytest.approx(lti_parameters()["stiffness_n_per_m"] * s_mm * 1e-3,
                                       rel=1e-6)
    patient = with_force_law(patient, "hill")
    base = muscle_state(R, healthy_activations, patient)
    l0, lopt = float(base.fibre_length_norm[1]), float(patient.optimal_fibre_length[1])
    assert l0 < 1.0
    s_ascending = (1.0 - l0) * lopt
    f_max = float(patient.f_max[1])
    passive, active = [], []
    for s_mm in (0.0, 1.0, 2.0, 3.0, 4.0):
        st = muscle_state(R, healthy_activations, resected(patient, MR, s_mm * 1e-3))
        assert float(st.fibre_length_norm[1]) == pytest.approx(l0 + s_mm * 1e-3 / lopt, abs=1e-12)
        assert s_mm * 1e-3 < s_ascending
        passive.append(f_max * float(st.passive_factor[1]))
        active.append(f_max * float(st.active_factor[1]) * float(healthy_activations[1]))
        # the other muscles are untouched
        assert np.allclose(np.delete(np.asarray(st.tension), 1), np.delete(np.asarray(base.tension), 1))
    assert all(b > a for a, b in zip(passive, passive[1:]))
    assert all(b > a for a, b in zip(active, active[1:]))


def test_caps_data():
    assert default_resection_caps_mm() == {"MR": 6.0, "LR": 8.0}
    from pineye.surgery.operations import default_caps_mm

    assert default_caps_mm() == {"LR": 10.0, "MR": 6.5}  # resection rows did not leak in


def test_two_muscle_alternatives_respect_every_cap_and_correct_35pd(plan35, alternatives35):
    assert plan35.exceeds_cap
    bil, rr = alternatives35["bilateral"], alternatives35["recess-resect"]
    for r in (bil, rr):
        assert not r.exceeds_cap and r.residual_at_cap is None
        for d in r.doses:
            assert d.rounded_mm <= d.cap_mm and d.exact_mm <= d.cap_mm
            assert d.rounded_mm % 0.5 == 0
        assert abs(r.residual.horizontal_pd) < 0.05
        assert abs(r.rounded_residual.horizontal_pd) < 3.0
        assert r.incomitance.preop is not None and r.incomitance.postop is not None
    assert {(d.muscle, d.action) for d in rr.doses} == {("LR", "recession"), ("MR", "resection")}
    assert [d.cap_mm for d in rr.doses] == [10.0, 6.0]
    assert [d.side for d in bil.doses] == ["right", "left"]
    text = format_alternatives(list(alternatives35.values()))
    assert "bilateral LR recession" in text and "MR resection" in text


def test_bilateral_shares_the_angle_and_is_laterally_comitant_by_symmetry(alternatives35):
    """Each eye carries half the deviation angle; with mirror-image eyes the right gaze of
    the pair is the mirror image of its left gaze, so right minus left vanishes."""
    bil = alternatives35["bilateral"]
    half = 100 * np.tan(np.arctan(0.35) / 2)
    assert [e.share_pd for e in bil.eyes] == pytest.approx([half, half], abs=1e-9)
    assert bil.doses[0].exact_mm == pytest.approx(bil.doses[1].exact_mm, abs=1e-12)
    assert abs(bil.incomitance.preop.right_minus_left_pd) < 1e-6
    assert abs(bil.incomitance.postop.right_minus_left_pd) < 1e-6


def test_recess_resect_split_search(alternatives35):
    rr = alternatives35["recess-resect"]
    feasible = [c for c in rr.candidates if c.feasible]
    assert feasible
    # more resection, less recession needed: the resected MR adducts
    recessions = [c.recession_mm for c in rr.candidates]
    assert all(b < a for a, b in zip(recessions, recessions[1:]))
    for c in rr.candidates:
        assert c.feasible == (c.recession_mm <= 10.0)
    best = min(feasible, key=lambda c: abs(c.right_minus_left_pd))
    assert rr.doses[1].exact_mm == best.resection_mm
    assert rr.doses[0].exact_mm == pytest.approx(best.recession_mm)
    assert "split search" in format_procedure_plan(rr)
    equal = plan_procedure(35.0, "exo", "recess-resect", criterion="equal-dose")
    r, s = equal.doses[0].exact_mm, equal.doses[1].exact_mm
    assert abs(r - s) == pytest.approx(min(abs(c.recession_mm - c.resection_mm)
                                           for c in equal.candidates if c.feasible))


def test_procedure_text_names_each_eyes_pathology(alternatives35):
    """The per-eye line says what explains the share: the comitant offset (not a force ratio
    of 1), or the paretic antagonist's force (the LR for an esotropia's MR surgery)."""
    bil = alternatives35["bilateral"]
    assert all(e.pathology == "comitant" and e.pathology_muscle is None for e in bil.eyes)
    text = format_procedure_plan(bil)
    assert "innervational offset" in text and "force x1.000" not in text
    paretic = plan_procedure(20.0, "eso", "bilateral", pathology="paretic")
    e = paretic.eyes[0]
    assert e.muscle == "MR" and e.pathology_muscle == "LR" and e.force_ratio < 1.0
    assert f"LR force x{e.force_ratio:.3f} (paretic)" in format_procedure_plan(paretic)


def test_tight_caps_leave_a_residual_and_are_never_exceeded():
    rr = plan_procedure(35.0, "exo", "recess-resect", cap_mm=5.0, resect_cap_mm=2.0)
    assert rr.exceeds_cap
    assert rr.doses[0].rounded_mm <= 5.0 and rr.doses[1].rounded_mm <= 2.0
    assert rr.doses[0].exceeds_cap
    assert rr.residual_at_cap.horizontal_pd > 1.0  # under-corrected exotropia
    assert all(not c.feasible for c in rr.candidates)
    assert "No recess-resect within the caps" in rr.advice


def test_bad_procedure_input():
    with pytest.raises(PineyeError, match="procedure must be one of"):
        plan_procedure(25.0, "exo", "transposition")
    with pytest.raises(PineyeError, match="recession_mm does not apply"):
        plan_procedure(25.0, "exo", "bilateral", recession_mm=5.0)
    with pytest.raises(PineyeError, match="share"):
        plan_procedure(25.0, "exo", "bilateral", share=1.5)
    with pytest.raises(InputError, match="resection cap must be between"):
        plan_procedure(25.0, "eso", "recess-resect", resect_cap_mm=-1)
    with pytest.raises(PineyeError, match="criterion"):
        plan_procedure(25.0, "exo", "recess-resect", criterion="cheapest")
    with pytest.raises(PineyeError, match="exceeds the 10 mm safety cap"):
        plan_procedure(25.0, "exo", "unilateral", recession_mm=11.0)


def test_cli_procedure(capsys):
    assert cli.main(["procedure", "--procedure", "bilateral", "--deviation", "35", "--exo",
                     "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["procedure"] == "bilateral" and not d["exceeds_cap"]
    assert "case" not in d
    assert cli.main(["procedure", "--procedure", "recess-resect", "--deviation", "35",
                     "--exo", "--share", "0.4"]) == 2
    assert "--share does not apply" in capsys.readouterr().err


def test_plan_command_reports_incomitance_and_alternatives(plan35):
    """What pineye.cli.run's plan command can route to (cli_clinical.plan_command)."""
    import argparse

    from pineye.cli.clinical import add_plan_procedure_flags, plan_command

    parser = argparse.ArgumentParser()
    add_pathology_flags(parser)
    add_plan_procedure_flags(parser)
    text = plan_command(parser.parse_args(["--deviation", "35", "--exo"]))
    assert "lateral incomitance: pre-op" in text and "two-muscle alternatives" in text
    d = json.loads(plan_command(parser.parse_args(["--deviation", "35", "--exo", "--json"])))
    assert d["recession_mm"] == pytest.approx(plan35.recession_mm)
    assert d["incomitance"]["postop"]["lateral_deg"] == 25.0
    assert [a["procedure"] for a in d["two_muscle_alternatives"]] == ["bilateral", "recess-resect"]
    small = plan_command(parser.parse_args(["--deviation", "20", "--exo"]))
    assert "lateral incomitance" in small and "two-muscle alternatives" not in small
    rr = plan_command(parser.parse_args(["--deviation", "35", "--exo", "--procedure",
                                         "recess-resect"]))
    assert "MR resection" in rr
    with pytest.raises(ValueError, match="--share does not apply"):
        plan_command(parser.parse_args(["--deviation", "35", "--exo", "--share", "0.4"]))


@pytest.mark.parametrize("value,cap,expected", [
    (9.25, 10.0, 9.5), (9.75, 10.0, 10.0), (9.2499, 10.0, 9.0), (8.75, 10.0, 9.0),
    (10.3, 10.0, 10.0), (6.6, 6.5, 6.5), (6.24, 6.75, 6.0), (0.25, 10.0, 0.5)])
def test_the_grid_rounds_halves_up_and_never_beyond_the_cap(value, cap, expected):
    """The rule a surgeon applies by hand (not Python's round-half-to-even: 8.75 -> 9.0)."""
    from pineye.surgery.operations import on_grid

    assert on_grid(value, cap) == expected


@pytest.mark.parametrize("kind", ["exo", "eso"])
def test_plans_and_procedures_share_the_grid_rule_and_are_one_family(kind):
    """The unilateral plan and the unilateral procedure report the same rounded dose; plan,
    plan_procedure and plan_measured's results are PlanResults with one name per shared
    idea: the unilateral procedure and a measured plan wrapping the plan agree with the plan
    on each (kind, deviation, doses, residuals, caps, model, options)."""
    from pineye.surgery.fit import MeasuredPlan
    from pineye.surgery.operations import on_grid
    from pineye.surgery.results import MuscleDose

    deviation = 25.0 if kind == "exo" else 15.0
    p = plan(deviation, kind)
    r = plan_procedure(deviation, kind, "unilateral")
    assert p.rounded_recession_mm == on_grid(p.recession_mm, p.cap_mm)
    assert r.doses[0].rounded_mm == p.rounded_recession_mm
    assert p.doses == (MuscleDose("patient", p.side, p.muscle, "recession", p.recession_mm,
                                  p.rounded_recession_mm, p.recession_chord_mm, p.cap_mm,
                                  p.exceeds_cap),)
    assert p.options.tone == p.tone and p.options.pathology == p.pathology == "comitant"
    _family_member(r, p)
    measured = MeasuredPlan(fit=None, plan=p)
    _family_member(measured, p)
    assert measured.steps is p.steps and measured.options == p.options
    with pytest.raises(AttributeError, match="has no attribute 'recession_mm'"):
        measured.recession_mm  # only the family's names are forwarded


def _family_member(result, reference):
    """``result`` carries every name of the plan-result family with ``reference``'s values
    (the doses' amounts, caps and cap flags; the options)."""
    from pineye.surgery.results import PLAN_RESULT_NAMES, PlanResult

    assert isinstance(result, PlanResult)
    for name in PLAN_RESULT_NAMES:
        if name in ("doses", "advice", "wall_time_s", "patient"):
            continue
        assert getattr(result, name) == getattr(reference, name), name
    ((mine, theirs),) = zip(result.doses, reference.doses)
    for name in ("eye", "side", "muscle", "action", "exact_mm", "rounded_mm", "cap_mm",
                 "exceeds_cap"):
        assert getattr(mine, name) == getattr(theirs, name), name
