"""The activation study over the field of gaze (pineye.studies.activations), on a coarse grid."""

import argparse
import csv
import json

import jax
import numpy as np
import pytest

from pineye.model.patient import MUSCLES
from pineye.model.rotations import fick_from_rotation, log_so3
from pineye.studies import activations as study

STEP, LIMIT = 15.0, 30.0
ALPHAS = (1e-3, 1.0)
SOLVERS = ("proxsuite", "quadprog", "daqp")


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("activation_study")


@pytest.fixture(scope="module")
def result(out_dir):
    return study.run_activation_study(out_dir, step_deg=STEP, limit_deg=LIMIT, alphas=ALPHAS,
                                      solvers=SOLVERS, progress=False)


def _gaze(result, h, v):
    k = np.flatnonzero(np.isclose(result["horizontal_deg"], h)
                       & np.isclose(result["vertical_deg"], v))
    assert k.size == 1, (h, v)
    return int(k[0])


def test_grid_and_target_rotations(result):
    assert np.allclose(result["axis_deg"], [-30, -15, 0, 15, 30])
    assert result["horizontal_deg"].size == 25
    h, v = np.array([25.0, -10.0, 0.0, 30.0]), np.array([20.0, -30.0, 15.0, 0.0])
    g = study.gaze_directions(h, v)
    fick, log = jax.jit(jax.vmap(fick_from_rotation)), jax.jit(jax.vmap(log_so3))
    for rotations in study.ROTATION_CONVENTIONS:
        Rs = study.target_rotations(h, v, rotations=rotations)
        assert np.allclose(np.asarray(Rs)[:, :, 0], g, atol=1e-14)  # R e_x = gaze
        hf, vf, tf = np.degrees(np.asarray(fick(Rs))).T
        assert np.allclose(hf, h) and np.allclose(vf, v)
        if rotations == "listing":  # rotation axes in Listing's plane (head y-z)
            assert np.max(np.abs(np.asarray(log(Rs))[:, 0])) < 1e-14
        else:
            assert np.max(np.abs(tf)) < 1e-12
    # Listing and Fick differ on oblique gaze only (false torsion), agree on the meridians
    tors = result["target_torsion_fick_deg"]
    assert abs(tors[_gaze(result, 30, 30)]) > 1.0
    assert abs(tors[_gaze(result, 30, 0)]) < 1e-9 and abs(tors[_gaze(result, 0, -30)]) < 1e-9


def test_backends_agree_with_proxsuite(result):
    assert result["solvers"] == SOLVERS
    for solver in SOLVERS[1:]:
        a = result["agreement"][solver]
        assert a["max_abs_activation_diff"] < 1e-6, (solver, a)
        assert a["max_kkt_residual"] < 1e-9
        assert len(a["by_tone_alpha"]) == len(result["tones"]) * len(ALPHAS)
    assert result["reference"]["max_kkt_residual"] < 1e-9
    acts = result["activations"]
    assert np.all((acts >= 0) & (acts <= 1))


def test_both_tones_and_default_alpha_hold_the_gaze(result):
    from pineye.surgery.calibrations import default_tone

    assert result["tones"] == (default_tone(), 0.0)
    ia = ALPHAS.index(1e-3)
    res = np.linalg.norm(result["residual_torque_nmm"][:, ia], axis=-1)
    assert np.max(res) < 1e-3  # N·mm; holding 30 deg takes ~1 N·mm
    # a larger alpha trades torque for effort: a larger residual, less total activation
    res_big = np.linalg.norm(result["residual_torque_nmm"][:, ALPHAS.index(1.0)], axis=-1)
    assert np.max(res_big) > 10 * np.max(res)


@pytest.mark.parametrize("tone_index", [0, 1])
def test_agonists_are_recruited(result, tone_index):
    acts = result["activations"][tone_index, ALPHAS.index(1e-3), 0]
    axis = result["axis_deg"]

    def along(h_of, v_of, muscle):
        return np.array([acts[_gaze(result, h_of(x), v_of(x)), MUSCLES.index(muscle)]
                         for x in axis])

    pulls = {}
    for muscle, h_of, v_of in (("LR", lambda x: x, lambda x: 0.0),    # abduction
                               ("MR", lambda x: -x, lambda x: 0.0),   # adduction
                               ("SR", lambda x: 0.0, lambda x: x),    # elevation
                               ("IO", lambda x: 0.0, lambda x: x),
                               ("IR", lambda x: 0.0, lambda x: -x),   # depression
                               ("SO", lambda x: 0.0, lambda x: -x)):
        a = along(h_of, v_of, muscle)  # from 30 deg out of the field to 30 deg into it
        pulls[muscle] = a
        # every muscle is recruited into its field: monotone from 30 deg out of it to 15 deg
        # into it, more active at 30 deg in than in primary gaze, its peak in the field
        half = len(a) // 2
        assert np.all(np.diff(a[:half + 2]) >= -1e-9), (muscle, a)
        assert a[-1] > a[axis == 0][0] and np.argmax(a) > half, (muscle, a)
    # Each direction's agonists together are recruited monotonically over the whole meridian
    # (strictly from primary gaze on), by more than 0.05 from primary gaze to 30 deg. Under the LTI law (length-independent
    # active gain) the least-activation QP lets the IO take over elevation beyond 15 deg:
    # at the planning tone the SR alone goes 0.219 -> 0.249 (15 deg) -> 0.239 (30 deg), a dip
    # real SR motoneurons do not show (their rate rises with eye position in the on-direction,
    # Robinson 1970); that is the activation objective's (issue 13), not tested away here.
    for agonists in (("LR",), ("MR",), ("SR", "IO"), ("IR", "SO")):
        total = sum(pulls[m] for m in agonists)
        assert np.all(np.diff(total) >= -1e-9), (agonists, total)
        assert np.all(np.diff(total[axis >= 0]) > 0), (agonists, total)
        assert total[-1] > total[axis == 0][0] + 0.05, (agonists, total)


def test_lr_force_rises_with_abduction(result):
    ia = ALPHAS.index(1e-3)
    lr, mr = MUSCLES.index("LR"), MUSCLES.index("MR")
    forces = result["forces_n"]
    abducting = [_gaze(result, h, 0) for h in (0, 15, 30)]
    adducting = [_gaze(result, -h, 0) for h in (0, 15, 30)]
    # the pure least-activation QP (tone 0): agonist force rises monotonically into the field
    assert np.all(np.diff(forces[1, ia, 0, abducting, lr]) > 0)
    assert np.all(np.diff(forces[1, ia, 0, adducting, mr]) > 0)
    # with the planning tone the LR still pulls harder at 30 deg than in primary gaze
    assert forces[0, ia, 0, abducting[-1], lr] > forces[0, ia, 0, abducting[0], lr]
    # forces are muscle tensions: positive, and the grams are the newtons / 9.80665e-3
    assert np.all(forces > 0)


def test_rectus_table_and_measured_forces(result):
    rect = result["rectus"]
    h = np.asarray(rect["horizontal_deg"])
    assert rect["alpha"] == 1e-3 and rect["solver"] == "proxsuite"
    assert {-50.0, -15.0, 15.0, 50.0} <= set(h.tolist())
    assert np.all(np.diff(h) > 0)
    lr = MUSCLES.index("LR")
    for it, entry in enumerate(rect["by_tone"]):
        for x, on_grid, f_g in zip(h, rect["on_grid"], entry["LR_g"]):
            if on_grid:  # the meridian table is the grid's numbers
                k = _gaze(result, x, 0)
                f = result["forces_n"][it, ALPHAS.index(1e-3), 0, k, lr] / 9.80665e-3
                assert np.isclose(f_g, f, rtol=1e-12)
    checks = {(c["id"], c["muscle"], c["tone"]): c for c in result["measured"]}
    rows = study.load_measurements()
    assert rows and all(r["source"] for r in rows)
    assert len(checks) == sum(len(r["muscles"]) for r in rows) * len(result["tones"])
    t_plan, t0 = result["tones"]
    for m in ("LR", "MR"):
        with_tone = checks[("collins1975_out_of_field", m, t_plan)]
        without = checks[("collins1975_out_of_field", m, t0)]
        assert with_tone["horizontal_deg"] == -study.FIELD_SIGN[m] * 15.0
        # tonic co-contraction is what brings out-of-field tension towards the 8-12 g measured
        assert with_tone["model"] > without["model"] > 0
        lo, hi, v = with_tone["measured_min"], with_tone["measured_max"], with_tone["model"]
        assert with_tone["verdict"] == ("inside" if lo <= v <= hi else "below" if v < lo
                                        else "above")
    for c in result["measured"]:
        assert np.isfinite(c["model"])


def test_jit_batch_matches_unbatched(result):
    jc = result["jit_check"]
    assert jc["n_gazes"] == 5
    assert jc["max_abs_A_diff_nm"] < 1e-15 and jc["max_abs_b_diff_nm"] < 1e-15
    assert jc["max_abs_activation_diff"] < 1e-8


def test_files_written(result, out_dir):
    names = study.output_names(ALPHAS, result["tones"])
    for name in names:
        assert (out_dir / name).is_file() and (out_dir / name).stat().st_size > 0, name
    with open(out_dir / study.SWEEP_CSV) as f:
        rows = list(csv.DictReader(ln for ln in f if not ln.startswith("#")))
    assert len(rows) == len(result["tones"]) * len(ALPHAS) * len(SOLVERS) * 25
    assert not any("nan" in v.lower() for r in rows for v in r.values())
    r = rows[0]
    assert float(r["force_LR_g"]) == pytest.approx(float(r["force_LR_n"]) / 9.80665e-3)
    summary = json.loads((out_dir / study.SUMMARY_JSON).read_text())
    assert summary["agreement"]["daqp"]["max_abs_activation_diff"] < 1e-6
    assert (out_dir / study.RECTUS_PNG).read_bytes()[:4] == b"\x89PNG"


def test_refuses_to_overwrite(result, out_dir):
    small = dict(step_deg=STEP, limit_deg=LIMIT, alphas=(1e-3,), solvers=("proxsuite",),
                 tone=0.0, progress=False)
    before = (out_dir / study.SWEEP_CSV).read_text()
    with pytest.raises(FileExistsError, match=study.SWEEP_CSV):
        study.run_activation_study(out_dir, **small)
    assert (out_dir / study.SWEEP_CSV).read_text() == before
    again = study.run_activation_study(out_dir, force=True, **small)
    assert again["tones"] == (0.0,) and again["solvers"] == ("proxsuite",)
    assert (out_dir / study.SWEEP_CSV).read_text() != before


@pytest.mark.parametrize("kwargs,match", [
    (dict(alphas=(0.0,)), "alpha"),
    (dict(step_deg=-5.0), "step"),
    (dict(limit_deg=80.0), "limit"),
    (dict(solvers=("no-such-solver",)), "not installed"),
    (dict(tone=1.5), "tone"),
    (dict(rotations="helmholtz"), "rotations"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        study.run_activation_study(progress=False, **kwargs)


def test_cli_entry_points(tmp_path):
    parser = argparse.ArgumentParser()
    study.add_arguments(parser)
    flags = ["--step", "15", "--limit", "30", "--alpha", "0.001", "--solver", "daqp",
             "--tone", "0", "--no-progress", "--out", str(tmp_path)]
    args = parser.parse_args(flags)
    text = study.main(args)
    assert "daqp" in text and "collins1975_out_of_field" in text and "wrote:" in text
    assert (tmp_path / study.map_file_name(1e-3, 0.0)).is_file()
    with pytest.raises(FileExistsError, match="already exists"):
        study.main(args)
    args = parser.parse_args(flags + ["--force"])
    assert "wrote:" in study.main(args)


def test_left_eye_mirrors():
    """A left eye gives the same activations at the mirrored gaze (clinical angles)."""
    from pineye.model.patient import DEFAULT_PATIENT_FILE, load_patient_text, mirrored, parse_patient_xml, to_urdf

    left = load_patient_text(to_urdf(mirrored(parse_patient_xml(DEFAULT_PATIENT_FILE.read_text()))))
    kw = dict(step_deg=STEP, limit_deg=LIMIT, alphas=(1e-3,), solvers=("proxsuite",), tone=0.0,
              progress=False)
    right = study.run_activation_study(**kw)
    other = study.run_activation_study(patient=left, **kw)
    assert other["side"] == "left"
    assert np.allclose(right["activations"], other["activations"], atol=1e-8)
