"""Field of gaze: force laws, pathologies of three kinds, plant checks, the comitant
command's cyclovertical share, the recessed path's geometry, and the published targets.

Where the model misses a target the nine-gaze table prints a "target missed" line under
the table, and the test asserts that line is there and states the table's number (the
targets section below); elsewhere a test asserts the number the model gives.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from pineye.errors import InputError
from pineye.clinical.ninegaze import nine_gaze
from pineye.model.forcelaw import with_force_law
from pineye.model.plant import activation_torque_map, muscle_state, net_torque
from pineye.solvers.versions import listing_rotation
from pineye.studies import plantchecks
from pineye.studies.comitance import comitance_study
from pineye.surgery.arguments import resolve_patient
from pineye.surgery.planning import plan
from pineye.surgery.stepwise import healthy_activations


def _h(table, name):
    return next(r.horizontal_pd for r in table if r.position == name)


@pytest.fixture(scope="module")
def lti():
    return resolve_patient(None, "active", "lti")


@pytest.fixture(scope="module")
def hill():
    return resolve_patient(None, "active", "hill")


def test_laws_agree_in_primary_gaze(lti, hill):
    a = jnp.full(6, 0.1)
    t_lti = muscle_state(jnp.eye(3), a, lti.patient).tension
    t_hill = muscle_state(jnp.eye(3), a, hill.patient).tension
    # pulleys at rest in primary gaze: the LTI law is matched to Hill there (clamp ~1e-30)
    np.testing.assert_allclose(np.asarray(t_lti), np.asarray(t_hill), rtol=1e-9)


@pytest.mark.parametrize("law", ["lti", "hill"])
def test_qp_torque_map_is_exact_for_taut_muscles(lti, law):
    p = with_force_law(lti.patient, law)
    R = jnp.asarray(listing_rotation(math.radians(20), 0.05, 1.0))
    a = jnp.asarray([0.2, 0.05, 0.1, 0.1, 0.1, 0.1])
    A, b = activation_torque_map(R, p)
    np.testing.assert_allclose(np.asarray(A @ a + b), np.asarray(net_torque(R, a, p)),
                               atol=1e-12)


def test_lti_tension_is_linear_in_length_with_one_slope(lti):
    # parallel lines (Collins 1975, Simonsz 1986): dT/dL the same at every innervation
    p = lti.patient
    R = jnp.asarray(listing_rotation(math.radians(10), 0.0, 1.0))
    t0 = muscle_state(R, jnp.full(6, 0.05), p)
    t1 = muscle_state(R, jnp.full(6, 0.30), p)
    dt = np.asarray(t1.tension - t0.tension)
    gain = np.asarray(p.f_max * p.curves.active(p.law.reference_fibre_length))
    # the recti (taut; the obliques are near slack at a = 0.05, where the clamp bends)
    np.testing.assert_allclose(dt[:4], 0.25 * gain[:4], rtol=1e-9)


def test_mechanism_hill_recessed_lr_has_no_active_force_in_abduction(hill):
    # Issue 13's mechanism, measured: after the planned LR recession for 25 PD exo
    # (overacting, Hill) the LR at the 25 deg abduction target sits at ~0.557 l_opt where
    # the Hill active curve is ~0 (f_A ~0.004; the fellow eye's LR 0.51).
    from pineye.surgery.kernels import jit_recessed, jit_with_force_ratio
    from pineye.surgery.stepwise import MUSCLE_MASKS

    p = plan(25, "exo", pathology="overacting", force_law="hill", tone=0.094358)
    m = MUSCLE_MASKS["LR"]
    post = jit_recessed(jit_with_force_ratio(hill.patient, m, p.force_ratio), m,
                        p.rounded_recession_mm * 1e-3)
    R = jnp.asarray(listing_rotation(math.radians(25), 0.0, 1.0))
    s = muscle_state(R, jnp.zeros(6), post)
    assert float(s.fibre_length_norm[0]) == pytest.approx(0.557, abs=0.005)
    assert float(s.active_factor[0]) < 0.01


def test_plan_names_its_pathology_and_law():
    p = plan(20, "exo")
    d = p.to_dict()
    assert d["pathology"] == "comitant" and d["force_law"] == "lti"
    # the command of gaze + offset, the offset iterated until the unoperated eye sits at
    # 20 PD (the QP's residual torque leaves it ~1e-4 PD short at atan(0.2) itself)
    assert d["innervation_offset_deg"] == pytest.approx(math.degrees(math.atan(0.2)), abs=1e-3)
    assert d["innervation_offset_deg"] != math.degrees(math.atan(0.2))
    assert d["force_ratio"] == 1.0
    with pytest.raises(InputError, match="pathology must be one of"):
        plan(20, "exo", pathology="innervational")


def test_planned_recessions_against_clinical_intervals():
    # Target: 15/20/25 PD inside [7.5, 9], [7.5, 9.5], [8, 10] mm. The model (LTI law,
    # comitant pathology, calibrated tone) gives 6.75 / 8.10 / 9.25 mm: 20 and 25 PD
    # inside, 15 PD 0.7 mm short (the linear law makes the dose nearly proportional to the
    # deviation; the clinical table has a large intercept). Reported, not tuned.
    r = {pd: plan(pd, "exo").recession_mm for pd in (15, 20, 25)}
    assert 7.5 <= r[20] <= 9.5 and 8.0 <= r[25] <= 10.0
    assert r[15] == pytest.approx(6.75, abs=0.05)


def test_comitant_exotropia_nine_gaze_25pd():
    ng = nine_gaze(25, "exo")
    pre, post = ng.preop, ng.postop
    assert ng.pathology == "comitant"
    # pre-op comitant by construction of the innervational pathology (target met)
    for g in ("right", "left"):
        assert abs(_h(pre, g) - _h(pre, "primary")) <= 1e-3
    assert abs(_h(post, "primary")) < 1.5
    # the side-gaze targets are checked (and a miss printed) in the targets section


def test_lr_paresis_esotropia_grows_in_abduction():
    # The physics of a palsy: a weak LR is most in demand in its own field (abduction),
    # so the esotropia grows there and shrinks in adduction (where the MR does the work).
    # Target > 10 PD growth at 25 deg: the model gives 6.7 PD (LTI law, calibrated tone
    # 0.21455; reported as a miss under the nine-gaze table).
    ng = nine_gaze(20, "eso", pathology="paretic", procedure="none")
    grow = _h(ng.preop, "primary") - _h(ng.preop, "right")
    assert ng.pathology == "paretic"
    assert grow > 5.0
    assert grow == pytest.approx(6.69, abs=0.1)
    assert _h(ng.preop, "left") > _h(ng.preop, "primary")


def test_plant_checks(lti, hill):
    a = healthy_activations(lti).activations
    k = plantchecks.passive_stiffness_g_per_deg(lti.patient, a)
    lo, hi = plantchecks.SIMONSZ_STIFFNESS_G_PER_DEG
    # the LTI slope is derived from Simonsz's midpoint: a consistency check for that law
    assert lo <= k <= hi
    duct = plantchecks.forced_duction_g(lti.patient)
    # Kang 2020 lateral 44.8 g: the model's 45.5 g for abduction lands in 45-49 g;
    # medial 49.0 g: the model gives 55.1 g (outside the band; reported)
    assert 44.8 <= duct["abduction"] <= 49.0
    assert duct["adduction"] == pytest.approx(55.1, abs=1.0)
    # the Hill law (reported): 54.5 / 71.9 g
    h = plantchecks.forced_duction_g(hill.patient)
    assert h["abduction"] > 50 and h["adduction"] > 65


def test_comitant_pathology_choice_constant_offset_is_incomitant_before_surgery(exo25_study):
    """The two innervational readings of a comitant deviation (pineye.studies.comitance):
    the command for gaze + deviation (the default) is comitant before surgery; the command
    for gaze plus a constant offset rotates the eye less where the plant is stiffer (no
    activation is clipped at the shipped defaults: the orbit's cubic term) and shows > 5 PD
    less exodeviation in both lateral gazes at 25 deg: lateral incomitance by Yoon & Kim's
    criterion in every patient, which Repka & Arnoldi 1991 found in 3 of 40."""
    gaze, const = exo25_study.tables["position/free"], exo25_study.tables["constant/free"]
    assert all(v == pytest.approx(25.0, abs=0.01) for v in gaze["preop"].values()), gaze
    assert const["preop"]["primary"] == pytest.approx(25.0, abs=1e-6)
    assert 25.0 - const["preop"]["right"] > 5.0 and 25.0 - const["preop"]["left"] > 5.0
    # in primary gaze the constant offset and the whole command give the eye the same
    # command: the same plan corrects both alike
    whole = exo25_study.tables["gaze/free"]
    assert const["postop"]["primary"] == pytest.approx(whole["postop"]["primary"], abs=1e-9)


# ----------------------------------------------------------------------------- the mechanism


@pytest.fixture(scope="module")
def exo25_study():
    return comitance_study(25.0, "exo")


def _row(study, position, component="horizontal"):
    return next(r for r in study.mechanism
                if r.position == position and r.component == component)


def test_comitance_study_parts_sum_and_match_the_nine_gaze_table(exo25_study):
    """The mechanism's sources sum to its totals, and its exact correction (the patient
    eye's own equilibria) is the change of the version table's deviation (another code path:
    versions.version_angles) in every gaze: the fellow eye is unoperated."""
    s = exo25_study
    assert {(r.position, r.component) for r in s.mechanism} == {
        ("primary", "horizontal"), ("right", "horizontal"), ("left", "horizontal"),
        ("primary", "vertical"), ("up", "vertical"), ("down", "vertical")}
    for r in s.mechanism:
        assert r.secant_stiffness_nmm_per_rad == pytest.approx(
            r.secant_orbit_nmm_per_rad + sum(r.secant_by_muscle_nmm_per_rad.values()), rel=1e-9)
        assert r.stiffness_nmm_per_rad == pytest.approx(
            r.stiffness_orbit_nmm_per_rad + sum(r.stiffness_by_muscle_nmm_per_rad.values()),
            rel=1e-9)
        assert r.torque_change_nmm == pytest.approx(
            sum(r.torque_change_by_muscle_nmm.values()), rel=1e-9)
        # only the recessed LR's torque changes
        assert abs(r.torque_change_by_muscle_nmm["MR"]) < 1e-12
        # exo +: an abducting correction is a larger exodeviation; hyper + is elevation
        # the rows hold the pre-op command: the whole command's post-op table
        t = s.tables if r.component == "horizontal" else s.vertical_tables
        pre, post = t["gaze/free"]["preop"][r.position], t["gaze/free"]["postop"][r.position]
        assert r.correction_deg == pytest.approx(
            math.degrees(math.atan(post / 100)) - math.degrees(math.atan(pre / 100)), abs=2e-3)
        if r.component == "horizontal":
            assert r.secant_stiffness_nmm_per_rad > 0 and r.stiffness_nmm_per_rad > 0


@pytest.fixture(scope="module")
def small_recessions():
    """1 mm recessions, 15 PD: exo and eso on straight paths, exo on wrapped paths."""
    return {(k, p): comitance_study(15.0, k, recession_mm=1.0, paths=p)
            for k, p in (("exo", "straight"), ("eso", "straight"), ("exo", "wrapped"))}


def test_comitance_study_first_newton_step_is_the_correction_of_a_small_surgery(
        small_recessions):
    """For a 1 mm recession the torque change over the tangent stiffness at the pre-op
    position is the exact correction to a few per cent: the Jacobian, its sign and the
    torque change are right (exo: LR, the correction adducts; eso: MR, it abducts). The
    sign is asserted where the correction is larger than 0.1 deg: on straight paths the
    adducted eye's LR barely shortens (next test), and its 0.02 deg there follows the
    cyclovertical share of the eye's own position."""
    for (kind, _), s in small_recessions.items():
        for r in (r for r in s.mechanism if r.component == "horizontal"):
            assert r.linear_correction_deg == pytest.approx(r.correction_deg, rel=0.05,
                                                            abs=2e-3)
            if abs(r.correction_deg) > 0.1:
                assert (r.correction_deg < 0) == (kind == "exo")
    assert all(abs(r.correction_deg) > 0.1 for s in small_recessions.values()
               for r in s.mechanism if r.component == "horizontal" and r.position == "primary")


def test_straight_paths_lose_a_small_recession_in_adduction(small_recessions):
    """Why straight paths cannot give a comitant recession: the straight pulley-insertion
    segment of an adducted eye's LR cuts through the globe, so moving the insertion 1 mm back
    along the sclera barely shortens it: the recession removes < 10 % of its primary-gaze
    torque at 25 deg of adduction. Wrapped on the globe the same 1 mm removes about the same
    torque in every gaze (the muscle lies on the sclera there: 1 mm recessed = 1 mm slack)."""
    straight = small_recessions[("exo", "straight")]
    wrapped = small_recessions[("exo", "wrapped")]
    prim, add = _row(straight, "primary"), _row(straight, "left")
    assert abs(add.torque_change_nmm) < 0.1 * abs(prim.torque_change_nmm)
    w = [-_row(wrapped, p).torque_change_nmm for p in ("primary", "right", "left")]
    assert all(t > 0 for t in w) and min(w) / max(w) > 0.8


def test_comitance_study_left_eye_mirrors(exo25_study, tmp_path):
    """A left patient eye (the mirrored file): the same numbers, its abduction to the left."""
    from pineye.model.patient import DEFAULT_PATIENT_FILE, mirrored, parse_patient_xml, to_urdf

    left_file = tmp_path / "left.urdf"
    left_file.write_text(to_urdf(mirrored(parse_patient_xml(DEFAULT_PATIENT_FILE.read_text()))))
    left = comitance_study(25.0, "exo", patient=str(left_file))
    assert left.side == "left"
    assert left.drift_pd("position")["abduction"] == pytest.approx(
        exo25_study.drift_pd("position")["abduction"], abs=1e-4)
    assert left.drift_pd("position")["adduction"] == pytest.approx(
        exo25_study.drift_pd("position")["adduction"], abs=1e-4)
    mirror = {"primary": "primary", "right": "left", "left": "right"}
    for r in exo25_study.mechanism:
        m = _row(left, mirror.get(r.position, r.position), r.component)
        assert m.torque_change_nmm == pytest.approx(r.torque_change_nmm, rel=1e-5)
        assert m.secant_orbit_nmm_per_rad == pytest.approx(r.secant_orbit_nmm_per_rad, rel=1e-5)
        assert m.correction_deg == pytest.approx(r.correction_deg, abs=1e-4)


def test_comitance_study_mechanism_at_the_shipped_defaults(exo25_study):
    """What drives the post-operative drift of a 25 PD exotropia after LR recession
    (README, field of gaze): in abduction the recession removes more torque than in
    primary gaze (the recessed LR's straight path loses moment arm), but the eye, corrected
    from about 39 to 27 deg, is stiffer still, and the orbit's cubic term is nearly all of
    that stiffening; in adduction the torque removed is about the same and the stiffness
    rises from the orbit and the horizontal recti together. The drift is reported, not met:
    issue 13 asks for <= 5 PD."""
    s = exo25_study
    prim, abd, add = _row(s, "primary"), _row(s, "right"), _row(s, "left")
    assert abd.torque_change_nmm < 1.2 * prim.torque_change_nmm  # more abducting torque lost
    rise = abd.secant_stiffness_nmm_per_rad - prim.secant_stiffness_nmm_per_rad
    orbit_rise = abd.secant_orbit_nmm_per_rad - prim.secant_orbit_nmm_per_rad
    assert rise > 0 and orbit_rise > 0.9 * rise
    assert abs(add.torque_change_nmm - prim.torque_change_nmm) < 0.05 * abs(prim.torque_change_nmm)
    add_rise = add.secant_stiffness_nmm_per_rad - prim.secant_stiffness_nmm_per_rad
    rect_rise = sum(add.secant_by_muscle_nmm_per_rad[m] - prim.secant_by_muscle_nmm_per_rad[m]
                    for m in ("LR", "MR"))
    assert add_rise > 0 and rect_rise > 0.4 * add_rise
    assert add.secant_orbit_nmm_per_rad > prim.secant_orbit_nmm_per_rad
    d = s.drift_pd("gaze/free")  # the former command (whole command for gaze + offset)
    assert d["abduction"] == pytest.approx(4.94, abs=0.1)  # LR 9 mm (calibrated tone 0.21455)
    assert d["adduction"] == pytest.approx(6.88, abs=0.1)
    # the constant-offset reading: the same plant, so its post-op drift is smaller and its
    # pre-op table loses > 5 PD in lateral gaze (test above)
    c = s.drift_pd("constant")
    assert abs(c["abduction"]) < 3.0 and abs(c["adduction"]) < 3.5


def test_comitance_study_cli(capsys):
    from pineye.cli import main

    assert main(["study", "comitance", "--deviation", "15", "--eso", "--recession", "3"]) == 0
    out = capsys.readouterr().out
    assert "drift abd / add" in out and "MR recession 3" in out
    assert "by source, PD (same surgery)" in out and "V up" in out
    assert main(["study", "comitance", "--deviation", "-3", "--exo"]) == 2
    assert main(["study", "comitance", "--deviation", "25", "--exo", "--lateral", "nan"]) == 2


def test_a_recessed_lr_behind_the_centre_of_rotation_turns_depressor_in_up_gaze(exo25_study):
    """The post-op vertical pattern after LR recession (README): the 9.5 mm recession puts
    the LR's insertion behind the centre of rotation, so in up gaze it moves down with the
    globe and the recessed LR adds a depressing torque there, an elevating one in down gaze,
    almost none in primary gaze; the eye is then hypo in up gaze and hyper in down gaze."""
    s = exo25_study
    up, down, prim = (_row(s, p, "vertical") for p in ("up", "down", "primary"))
    assert up.torque_change_nmm < 0 < down.torque_change_nmm
    assert abs(prim.torque_change_nmm) < 0.05 * min(-up.torque_change_nmm,
                                                    down.torque_change_nmm)
    # the recessed LR is the source (the other muscles' torque is unchanged at R0)
    assert up.torque_change_by_muscle_nmm["LR"] == pytest.approx(up.torque_change_nmm)
    post = s.vertical_tables["gaze/free"]["postop"]
    assert post["up"] < post["primary"] < post["down"]


# ----------------------------------------------------------------------------- the targets
#
# The field-of-gaze targets, from the nine-gaze tables on the emmetropic eye with the
# shipped defaults (the same numbers `pineye ninegaze --json` prints). A target the model
# meets is asserted met; one it misses must be printed under the table as a "target
# missed" line (NineGaze.target_misses) that states the number: each test checks one way
# or the other, so either a regression or a stale miss line fails it.

TARGET_CASES = {
    "exo 15": dict(deviation_pd=15, kind="exo"),
    "exo 25": dict(deviation_pd=25, kind="exo"),
    "exo 35 bilateral": dict(deviation_pd=35, kind="exo", procedure="bilateral"),
    "exo 25 recess-resect": dict(deviation_pd=25, kind="exo", procedure="recess-resect"),
    "eso 15": dict(deviation_pd=15, kind="eso"),
    "eso 25": dict(deviation_pd=25, kind="eso"),
}


@pytest.fixture(scope="module")
def target_tables():
    return {name: nine_gaze(**kw) for name, kw in TARGET_CASES.items()}


def _misses(ng, words):
    return [m for m in ng.target_misses if words in m]


def _printed(line, value):
    """The miss line states the value (2 decimals, signed)."""
    return f"{value:+.2f}" in line


@pytest.mark.parametrize("name", list(TARGET_CASES))
def test_target_no_vertical_deviation_after_a_horizontal_surgery(target_tables, name):
    """|V| <= 1 PD in primary gaze, <= 2 PD in the other eight, torsion <= 1 deg in primary
    (Struck & Daley 2013; Cho & Lee 2014), on an eye with no vertical deviation before."""
    ng = target_tables[name]
    assert max(abs(r.vertical_pd) for r in ng.preop) <= 0.01  # none before surgery
    post = {r.position: r for r in ng.postop}
    # primary gaze: met by the command's construction (pineye.model.innervation)
    assert abs(post["primary"].vertical_pd) <= 1.0
    assert abs(post["primary"].torsion_deg) <= 1.0
    assert not _misses(ng, "torsion")
    worst = max((r for r in ng.postop if r.position != "primary"),
                key=lambda r: abs(r.vertical_pd))
    lines = _misses(ng, "target missed: vertical")
    if abs(worst.vertical_pd) <= 2.0:
        assert not lines
    else:  # missed: printed, with the worst gaze and its number
        assert len(lines) == 1 and _printed(lines[0], worst.vertical_pd), ng.target_misses
        assert f"in {worst.position} gaze" in lines[0] and "MRI" in lines[0]


@pytest.mark.parametrize("name", ["exo 15", "exo 25", "eso 15", "eso 25", "exo 35 bilateral"])
def test_target_a_v_difference_changed_by_at_most_5pd(target_tables, name):
    ng = target_tables[name]
    pre, post = ({r.position: r.horizontal_pd for r in t} for t in (ng.preop, ng.postop))
    change = (post["up"] - post["down"]) - (pre["up"] - pre["down"])
    lines = _misses(ng, "up minus down")
    if abs(change) <= 5.0:
        assert not lines
    else:
        assert len(lines) == 1 and _printed(lines[0], change)


@pytest.mark.parametrize("name", ["exo 15", "exo 25", "eso 25", "exo 35 bilateral"])
def test_target_side_gaze_after_surgery(target_tables, name):
    """Lateral minus primary within +-5 PD (Yoon & Kim 2014; Ismail et al. 2021); in
    abduction of an eye whose LR was recessed within [-5, +2] PD."""
    ng = target_tables[name]
    post = {r.position: r.horizontal_pd for r in ng.postop}
    recessed_lr = {op["eye"] for op in ng.operations
                   if op["muscle"] == "LR" and op["action"] == "recession"}
    for gaze, role in (("right", "patient"), ("left", "fellow")):  # right eyes charted
        drift = post[gaze] - post["primary"]
        lo, hi = (-5.0, 2.0) if role in recessed_lr else (-5.0, 5.0)
        lines = _misses(ng, f"target missed: {gaze} gaze minus primary")
        if lo <= drift <= hi:
            assert not lines
        else:
            assert len(lines) == 1 and _printed(lines[0], drift), ng.target_misses
            assert ("abduction" in lines[0]) == (role in recessed_lr)


@pytest.fixture(scope="module")
def paresis_tables():
    return {deg: nine_gaze(20, "eso", pathology="paretic", procedure="none", lateral_deg=deg)
            for deg in (15.0, 25.0)}


def test_target_lr_paresis_shape(paresis_tables):
    """A sixth nerve palsy (Wong, Tweed & Sharpe 2002): the eso grows toward the paretic
    LR's field at 15 and 25 deg, by >= 10 PD at 25 deg and by at least the fall toward
    adduction; adduction not exo; no vertical deviation (|V| <= 1 PD). Missed parts are
    printed under the table."""
    for deg, ng in paresis_tables.items():
        pre = {r.position: r for r in ng.preop}
        assert pre["primary"].horizontal_pd == pytest.approx(-20.0, abs=1e-3)
        grow = pre["primary"].horizontal_pd - pre["right"].horizontal_pd
        assert grow > 0.0  # the eso grows toward abduction (met at both)
        assert pre["left"].horizontal_pd <= 0.0  # adduction not exo (met)
        fall = pre["left"].horizontal_pd - pre["primary"].horizontal_pd
        lines = _misses(ng, "the paresis's eso grows")
        if deg != 25.0:
            assert not lines
        elif grow >= 10.0 and grow >= fall:
            assert not lines
        else:
            assert len(lines) == 1 and _printed(lines[0], grow) and _printed(lines[0], fall)
        assert not _misses(ng, "exo in adduction")
        v = pre["primary"].vertical_pd
        lines = _misses(ng, "paresis's vertical")
        if abs(v) <= 1.0:
            assert not lines
        else:  # the strength pathology keeps the gaze's whole command (printed, not met)
            assert len(lines) == 1 and _printed(lines[0], v)


def test_target_misses_are_printed_under_the_table(target_tables):
    from pineye.cli.clinical import format_nine_gaze

    ng = target_tables["exo 25"]
    text = format_nine_gaze(ng)
    table_end = text.index("pre-operative (horizontal PD")
    for m in ng.target_misses:
        assert f"  {m}" in text[:table_end]
    assert '"target_misses"' in ng.to_json()


# ----------------------------------------------------------------------------- the sources


def test_a_held_path_keeps_its_line_of_action_and_loses_the_recession_arc(lti):
    """A path held where the unoperated insertion held it (the study's variant,
    pineye.model.insertions.held_at): after a 6 mm LR recession its leaving point and line
    of action are the unoperated ones at every gaze, and it is 6 mm shorter (the arc on the
    12 mm sphere); the model's free straight path instead swings to the new insertion."""
    from pineye.model.insertions import held_at
    from pineye.surgery.kernels import jit_recessed
    from pineye.surgery.stepwise import MUSCLE_MASKS

    p = lti.patient
    assert np.max(np.abs(np.asarray(held_at(p, p).held_arc))) < 1e-15
    free = jit_recessed(p, MUSCLE_MASKS["LR"], 6e-3)
    held = held_at(free, p)
    assert float(held.held_arc[0]) == pytest.approx(6e-3, rel=1e-9)
    for h, v in ((0.0, 0.0), (25.0, 0.0), (0.0, 25.0)):
        R = jnp.asarray(listing_rotation(math.radians(h), math.radians(v), 1.0))
        s0, s1, s2 = (muscle_state(R, jnp.full(6, 0.2), q) for q in (p, held, free))
        np.testing.assert_allclose(np.asarray(s1.moment_arm), np.asarray(s0.moment_arm),
                                   atol=1e-15)
        assert float(s0.path_length[0] - s1.path_length[0]) == pytest.approx(6e-3, rel=1e-6)
        assert not np.allclose(np.asarray(s2.moment_arm[0]), np.asarray(s0.moment_arm[0]))


def test_comitance_study_splits_the_post_op_field_by_source(exo25_study):
    """The former model's post-op figures = construction (the whole command of gaze +
    offset against the cyclovertical share of the eye's own position) + path (the free
    straight segment to the recessed insertion against the path held where it was) + what
    is left with both removed; the vertical deviation in primary gaze is the construction's,
    in up and down gaze mostly the path's."""
    src = exo25_study.sources()
    for k, v in src.items():
        assert v["former"] == pytest.approx(v["construction"] + v["path"] + v["left"],
                                            abs=1e-9), k
    prim, up, down = src["V primary"], src["V up"], src["V down"]
    assert abs(prim["former"]) > 2.0 and abs(prim["construction"]) > 0.8 * abs(prim["former"])
    assert abs(prim["former"] - prim["construction"]) <= 1.0  # the default's primary gaze
    for v in (up, down):
        assert abs(v["path"]) > abs(v["construction"]) and abs(v["path"]) > 2.0
