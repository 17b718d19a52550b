"""Clinical outputs: Listing targets, version gazes (Hering), nine-gaze table, incomitance,
Hess chart and the clinical CLI commands."""

import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from pineye import cli
from pineye.checks import require_finite
from pineye.clinical.ninegaze import incomitance_report, nine_gaze_for
from pineye.solvers.versions import (GazeDeviation, eye_gaze_angles, lateral_positions, listing_rotation,
                                     nine_gaze_positions, version_angles)
from pineye.surgery.cases import Case, EyeCase, eyes_in_version, unilateral_case
from pineye.surgery.incomitance import lateral_incomitance
import jax

from pineye.solvers.equilibrium import torque_and_jacobian
from pineye.clinical.hess import hess_chart_for, hess_figure, hess_positions, plot_hess
from pineye.model.plant import muscle_state
from pineye.surgery.operations import Operation
from pineye.surgery.procedures import plan_unilateral
from pineye.model.rotations import exp_so3, fick_from_rotation, log_so3
from pineye.errors import PineyeError


@pytest.fixture(scope="module")
def exo25():
    """The planning case of a 25 PD exotropia (the whole deviation in the right eye)."""
    return unilateral_case(25.0, "exo")


@pytest.fixture(scope="module")
def exo25_overacting():
    """The same deviation explained by an overacting LR under the Hill law: the seed paper's
    model, whose pre-op incomitance the first-order test below explains. (Under the LTI law at
    the planning tone the LR's tension is 28.2 g at 25 deg abduction and 28.9 g at 25 deg
    adduction: the stiffness term K (L - L_p) offsets the innervation's rise, so the
    mechanism's first premise, a harder-pulling LR in abduction, does not hold there.)"""
    return unilateral_case(25.0, "exo", pathology="overacting", force_law="hill")


@pytest.fixture(scope="module")
def healthy_case(exo25):
    """The same eye without pathology: force ratio 1, no surgery."""
    e = exo25.patient_eye
    eye = EyeCase("patient", e.model, "LR", 1.0, 0.0, e.primary_activations, "overacting")
    return Case("exo", 0.0, (eye,), exo25.alpha, exo25.tone, exo25.solver)


@pytest.fixture(scope="module")
def unilateral25():
    return plan_unilateral(25.0, "exo")


# ----------------------------------------------------------------------------- targets


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_listing_targets_have_the_asked_fick_angles_and_no_axis_along_the_line_of_sight(side):
    for h, v in [(25, 0), (-25, 0), (0, 25), (25, 25), (-30, -30), (15, -15)]:
        R = listing_rotation(math.radians(h), math.radians(v), side)
        fick = np.asarray(fick_from_rotation(jnp.asarray(R)))
        assert side * math.degrees(fick[0]) == pytest.approx(h, abs=1e-9)
        assert math.degrees(fick[1]) == pytest.approx(v, abs=1e-9)
        w = np.asarray(log_so3(jnp.asarray(R)))
        assert abs(w[0]) < 1e-12  # rotation axis in Listing's plane (y-z)
        if h and v:  # oblique gazes: Listing's "false torsion" in Fick coordinates
            assert abs(fick[2]) > 1e-3
    assert np.allclose(listing_rotation(0.0, 0.0), np.eye(3))


def test_nine_positions_are_the_diagnostic_set():
    pos = nine_gaze_positions(15)
    assert [p.name for p in pos][:3] == ["primary", "right", "left"]
    assert {(p.horizontal_deg, p.vertical_deg) for p in pos} == {
        (h, v) for h in (-15.0, 0.0, 15.0) for v in (-15.0, 0.0, 15.0)}
    with pytest.raises(PineyeError, match="lateral gaze"):
        nine_gaze_positions(float("nan"))
    assert len(hess_positions()) == 17


# ----------------------------------------------------------------------------- physics


def test_healthy_eye_has_no_deviation_in_any_gaze(healthy_case):
    """Hering with the healthy twin: the healthy eye goes exactly where its innervation was
    computed to hold it (residual torque of the QP only), in all nine positions and on the
    outer Hess field (30 deg, obliques included)."""
    ng = nine_gaze_for(healthy_case)
    for row in ng.preop:
        assert abs(row.horizontal_pd) < 0.05 and abs(row.vertical_pd) < 0.05, row
        assert abs(row.torsion_deg) < 0.05, row
    chart = hess_chart_for(healthy_case)
    for p in chart.points:
        assert p.preop_x_deg == pytest.approx(p.target_x_deg, abs=0.03)
        assert p.preop_y_deg == pytest.approx(p.target_y_deg, abs=0.03)
    assert not ng.incomitance_preop.flagged


def test_exotropia_primary_gaze_is_the_measured_deviation(exo25):
    ng = nine_gaze_for(exo25)
    primary = ng.preop[0]
    assert primary.position == "primary"
    assert primary.horizontal_pd == pytest.approx(25.0, abs=1e-5)


def test_fitted_exotropia_incomitance_has_the_sign_first_order_physics_predicts(exo25_overacting):
    """The overacting pathology (an LR force factor; the comitant default has none): why the exotropia is larger in abduction (right gaze of a right eye) than in adduction.

    The patient's eye differs from its healthy twin only by the LR force factor k (F_max x k
    scales its active and passive tension). Under the twin's innervation a_t the twin is in
    equilibrium at the target R_t, so the patient's eye feels the extra torque
    dT = (k - 1) tau_LR(R_t, a_t) and, to first order, rotates by d = -J^-1 dT (J its torque
    Jacobian at R_t). Two things make the abduction deviation the larger one: in abduction
    the LR carries the innervation (its tension, hence dT, is larger than in adduction, where
    it is only stretched), and the eye is less stiff there (in adduction the stretched,
    k-times-stronger LR adds passive stiffness). The first-order sign is computed here from
    the torques and Jacobians, and the full nonlinear table must agree with it.
    """
    exo25 = exo25_overacting
    e = exo25.patient_eye
    sick, healthy, k = e.pathological(), e.healthy, e.force_ratio
    inn = exo25.cache().get(healthy, [25.0, -25.0], [0.0, 0.0])
    first_order, lr_tension, stiffness = [], [], []
    for R, a in zip(inn.targets, inn.activations):
        R, a = jnp.asarray(R), jnp.asarray(a)
        s = muscle_state(R, a, healthy)
        dT = (k - 1.0) * s.tension[0] * s.moment_arm[0]
        _, J = jax.jit(torque_and_jacobian)(R, a, sick)
        d = -np.linalg.solve(np.asarray(J), np.asarray(dT))
        abduction = float(fick_from_rotation(exp_so3(jnp.asarray(d)) @ R)[0]
                          - fick_from_rotation(R)[0])
        first_order.append(abduction)
        lr_tension.append(float(s.tension[0]))
        stiffness.append(-float(J[1, 1]))  # horizontal rotations are about the y axis
    # The eye is softer in abduction (0.0099 vs 0.0157 N·m/rad): that carries the sign. With
    # the dense force-length table and the recalibrated tone 0.2005 the LR's tension is about
    # equal at 25 deg abduction and adduction (21.2 vs 22.0 g; Collins 1975 measured ~40 g in
    # field against 8-12 g out of it): the activation objective's co-contraction, an open
    # item of issue 13, so the tension premise is reported, not asserted.
    assert stiffness[0] < stiffness[1]
    predicted = np.sign(first_order[0] - first_order[1])
    assert predicted > 0
    inc = lateral_incomitance(nine_gaze_for(exo25).preop)
    assert np.sign(inc.right_minus_left_pd) == predicted
    assert inc.abduction_minus_adduction_pd == inc.right_minus_left_pd  # right eye


def test_planned_recession_zeroes_the_primary_deviation_and_limits_abduction(exo25, unilateral25):
    exact = Operation("patient", "LR", "recession", unilateral25.doses[0].exact_mm)
    ng = nine_gaze_for(exo25, (exact,), procedure="exact")
    post = {r.position: r for r in ng.postop}
    assert abs(post["primary"].horizontal_pd) < 0.05
    # A recessed LR pulls less in its own field: the eye lags in abduction (less exo there
    # than in adduction), the incomitance seen after large unilateral recessions.
    assert post["right"].horizontal_pd < post["left"].horizontal_pd
    assert ng.incomitance_postop.right_minus_left_pd < 0


def test_incomitance_report_of_a_plan(unilateral25):
    from pineye.surgery.planning import plan

    p = plan(25.0, "exo")
    rep = incomitance_report(p)
    assert rep.postop is not None and rep.preop.lateral_deg == 25.0
    assert rep.postop.right_minus_left_pd == pytest.approx(
        unilateral25.incomitance.postop.right_minus_left_pd, abs=1e-9)
    assert "right minus left" in str(rep)
    assert "Lekskul" in rep.source and "Kassem" in rep.source
    with pytest.raises(PineyeError, match="needs a Plan"):
        incomitance_report(42)


def test_incomitance_ahead_compiles_what_the_report_runs(caplog):
    """``pineye plan`` compiles the incomitance's programs in a thread while the plan's
    compile (incomitance_ahead): after it, a plan's report compiles no single-gaze program
    (own position, equilibrium); a thread whose plan program is never traced starts nothing
    and ends at finish()."""
    import logging

    from pineye.clinical.ninegaze import IncomitanceAhead, incomitance_ahead
    from pineye.surgery.arguments import resolve_patient
    from pineye.surgery.planning import plan

    p = plan(25.0, "exo")  # the plan program is traced in this process (now or before)
    ahead = incomitance_ahead()
    ahead.finish()
    assert not ahead.running
    caplog.set_level(logging.WARNING)
    with jax.log_compiles():
        incomitance_report(p)
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation" in r.getMessage()]
    assert not [m for m in compiled if "_packed" in m or "equilibrium_deviation" in m], compiled
    idle = IncomitanceAhead(resolve_patient().patient, "a program never traced")
    assert idle.running
    idle.finish()
    assert not idle.running


def test_lateral_incomitance_definition():
    def row(name, h, pd):
        return GazeDeviation(name, h, 0.0, pd, 0.0, 0.0, math.degrees(math.atan(pd / 100)), 0.0)

    table = [row("primary", 0, 20.0), row("right", 25, 14.0), row("left", -25, 21.0)]
    inc = lateral_incomitance(table)
    assert inc.right_minus_left_pd == pytest.approx(-7.0)
    assert inc.primary_vs_lateral_pd == pytest.approx(6.0)
    assert inc.flagged and inc.flagged_primary_vs_lateral and inc.threshold_pd == 5.0
    left_eye = lateral_incomitance(table, side="left")
    assert left_eye.abduction_minus_adduction_pd == pytest.approx(7.0)
    mild = lateral_incomitance([row("primary", 0, 20.0), row("right", 25, 18.0),
                                row("left", -25, 21.0)])
    assert not mild.flagged and not mild.flagged_primary_vs_lateral
    with pytest.raises(PineyeError, match="right"):
        lateral_incomitance(table[:1])


def test_relative_deviation_of_two_eyes_adds_angles(exo25):
    """A fellow eye with the same pathology at the mirrored gaze: horizontal angles add."""
    e = exo25.patient_eye
    pair = Case("exo", 0.0, (e, dataclasses.replace(e, role="fellow", share_pd=0.0)),
                exo25.alpha, exo25.tone, exo25.solver)
    positions = lateral_positions()
    cache = exo25.cache()
    one = version_angles(positions, eyes_in_version(exo25), cache)
    two = version_angles(positions, eyes_in_version(pair), cache)
    d = one.per_eye_rad["patient"]
    # fellow in right gaze = patient-model eye in left gaze (adduction), and vice versa
    assert two.relative_rad[0, 0] == pytest.approx(2 * d[0, 0], abs=1e-12)
    assert two.relative_rad[1, 0] == pytest.approx(d[1, 0] + d[2, 0], abs=1e-12)
    assert two.relative_rad[1, 1] == pytest.approx(d[1, 1] - d[2, 1], abs=1e-12)


def test_require_finite_catches_nan():
    with pytest.raises(PineyeError, match="b\\[1\\]"):
        require_finite({"a": 1.0, "b": [0.0, float("nan")]}, "x")


# ----------------------------------------------------------------------------- Hess, CLI


def test_hess_chart_png(exo25, unilateral25, tmp_path):
    chart = hess_chart_for(exo25, unilateral25.operations_performed(),
                           procedure=unilateral25.description)
    centre = chart.points[0]
    assert centre.preop_x_deg == pytest.approx(math.degrees(math.atan(0.25)), abs=1e-4)
    # the chart's centre after surgery is the plan's primary-gaze residual on the 0.5 mm grid
    rounded = math.degrees(math.atan(unilateral25.rounded_residual.horizontal_pd / 100.0))
    # (the plan holds the aligned eye's command; the chart lets the cyclovertical share
    # follow the eye, pineye.model.innervation: 0.01 deg apart 0.25 mm off the exact dose)
    assert centre.postop_x_deg == pytest.approx(rounded, abs=0.02)
    # r* 9.25 mm rounds to 9.5 mm: 0.25 mm off the exact dose x ~4.6 PD/mm = 1.16 PD (0.66 deg)
    assert abs(centre.postop_x_deg) < math.degrees(math.atan(1.25 / 100.0))
    out = plot_hess(chart, tmp_path / "h.png")
    assert out.stat().st_size > 10_000
    with pytest.raises(PineyeError, match="post-operative"):
        plot_hess(hess_chart_for(exo25), tmp_path / "x.png", ("preop", "postop"))
    assert plot_hess(hess_chart_for(exo25), tmp_path / "pre.png").stat().st_size > 10_000


def test_cli_hess_writes_and_refuses_to_overwrite(tmp_path, capsys):
    argv = ["hess", "--deviation", "25", "--exo", "--recession", "8", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "unilateral LR recession 8 mm (given)" in text
    for name in ("hess_preop.png", "hess_postop.png", "hess.json"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "hess.json").read_text())
    assert data["fixing_eye"].startswith("left") and data["charted_eye"] == "right"
    assert cli.main(argv) == 2
    assert "hess_preop.png already exists" in capsys.readouterr().err
    assert cli.main(argv + ["--force"]) == 0
    capsys.readouterr()
    assert cli.main(["hess", "--deviation", "25", "--exo", "--procedure", "bilateral",
                     "--recession", "6", "--out", str(tmp_path / "b")]) == 2
    assert "--recession does not apply" in capsys.readouterr().err


def test_cli_ninegaze_json_and_text(capsys):
    assert cli.main(["ninegaze", "--deviation", "25", "--exo", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [r["position"] for r in d["preop"]][:3] == ["primary", "right", "left"]
    assert d["preop"][0]["horizontal_pd"] == pytest.approx(25.0, abs=1e-4)
    assert abs(d["postop"][0]["horizontal_pd"]) < 1.25  # 25 PD at 9.5 mm: -1.16 PD
    assert "right_minus_left_pd" in d["incomitance_postop"]
    assert cli.main(["gaze", "--deviation", "25", "--exo", "--lateral", "15"]) == 0
    text = capsys.readouterr().out
    assert "lateral incomitance, post-op" in text and "right abd" in text
    assert cli.main(["ninegaze", "--deviation", "25", "--exo", "--lateral", "60"]) == 2
    assert "lateral gaze angle" in capsys.readouterr().err


def test_batched_and_one_by_one_gaze_solves_agree(exo25):

    e = exo25.patient_eye
    inn = exo25.cache().get(e.healthy, [25.0, -25.0, 0.0, 10.0], [0.0, 0.0, 25.0, -10.0])
    batched = eye_gaze_angles(inn.targets, inn.activations, e.pathological(), batched=True)
    single = eye_gaze_angles(inn.targets, inn.activations, e.pathological(), batched=False)
    np.testing.assert_allclose(batched[0], single[0], atol=1e-12)
    np.testing.assert_allclose(batched[1], single[1], atol=1e-12)


def test_left_eye_table_is_the_mirror_of_the_right_eye_table(exo25):
    """A left patient eye (the mirrored file) with the same exotropia: its right gaze is its
    adduction, so its right/left rows are the right eye's left/right rows."""
    from pineye.model.patient import load_patient_text, mirrored, to_urdf

    right_pm = exo25.patient_eye.model
    left_pm = load_patient_text(to_urdf(mirrored(right_pm.spec)), where="mirrored")
    assert left_pm.side == "left"
    left = nine_gaze_for(unilateral_case(25.0, "exo", patient=left_pm))
    right = {r.position: r for r in nine_gaze_for(exo25).preop}
    swap = {"right": "left", "left": "right", "up-right": "up-left", "up-left": "up-right",
            "down-right": "down-left", "down-left": "down-right"}
    for row in left.preop:
        twin = right[swap.get(row.position, row.position)]
        assert row.horizontal_pd == pytest.approx(twin.horizontal_pd, abs=1e-6)
        assert row.vertical_pd == pytest.approx(twin.vertical_pd, abs=1e-6)
        assert row.torsion_deg == pytest.approx(twin.torsion_deg, abs=1e-6)
    assert left.incomitance_preop.abduction_minus_adduction_pd == pytest.approx(
        lateral_incomitance(nine_gaze_for(exo25).preop).abduction_minus_adduction_pd, abs=1e-6)


def test_hess_figure_leaves_the_matplotlib_backend_alone(exo25):
    """The library draws with the Figure API: a notebook's backend is not switched."""
    import matplotlib

    before = matplotlib.get_backend()
    fig = hess_figure(hess_chart_for(exo25))
    assert len(fig.axes) == 1 and matplotlib.get_backend() == before


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_gaze_axis_turns_toward_abduction_and_elevation_for_either_eye(side):
    """A small turn about gaze_axis('horizontal') abducts the eye by that angle in clinical
    signs (right and left eye alike), one about gaze_axis('vertical') elevates it; any other
    component is refused by name."""
    from pineye.solvers.versions import clinical_fick, gaze_axis

    t = 0.01
    h = np.asarray(clinical_fick(exp_so3(gaze_axis("horizontal", side) * t), side))
    v = np.asarray(clinical_fick(exp_so3(gaze_axis("vertical", side) * t), side))
    np.testing.assert_allclose(h, [t, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(v, [0.0, t, 0.0], atol=1e-12)
    with pytest.raises(PineyeError, match="torsional"):
        gaze_axis("torsional", side)
