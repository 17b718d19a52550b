"""Validation and studies: clinical tables, interval error, validation, calibration, myopia and
sensitivity studies, and their command line (small settings; files under tmp_path only)."""

import csv
import json
import math

import numpy as np
import pytest

from pineye.errors import NoSolutionError

from pineye import cli

from pineye.surgery import arguments, calibrations, planning
from pineye.solvers.activation import DEFAULT_TONE
from pineye.studies import calibration, clinical, figures, myopia, sensitivity, validation
from pineye.studies.clinical import interval_error, intervals
from pineye.errors import InputError, PineyeError

TONE = DEFAULT_TONE  # explicit, so that the tests do not depend on a shipped calibration
HEADER = ("procedure,muscle,deviation_kind,pd,pd_max,min_mm,max_mm,source,dose_basis,status,"
          "use,note\n")
GOOD = "unilateral recession,LR,exo,20,,7.5,9.5,test source,per muscle,derived,validation,\n"


def read_rows(path):
    with open(path, encoding="utf-8") as f:
        return list(csv.DictReader(ln for ln in f if not ln.startswith("#")))


def write_table(tmp_path, body, header=HEADER, name="table.csv"):
    p = tmp_path / name
    p.write_text(header + body, encoding="utf-8")
    return p


# ----------------------------------------------------------------------------- tables


def test_bundled_table_gives_the_derived_lr_intervals_and_keeps_bases_apart():
    table = clinical.load_clinical_table()
    lr = intervals(table)  # unilateral recession, LR, exo
    assert [(i.pd, i.min_mm, i.max_mm) for i in lr] == [(15, 7.5, 9.0), (20, 7.5, 9.5),
                                                       (25, 8.0, 10.0)]
    assert all(i.status == "derived" and i.dose_basis == "per muscle" for i in lr)
    # esotropia: the unilateral model is scored only against unilateral MR points
    mr = intervals(table, "unilateral recession", "MR", "eso")
    assert [i.pd for i in mr] == [10, 16]
    bilateral = intervals(table, "bilateral recession", "MR", "eso")
    assert [(i.pd, i.min_mm) for i in bilateral][:2] == [(15, 3.0), (20, 3.5)]
    # every row has a source; reference rows (e.g. Feretis 11.5-12 mm) are not intervals
    assert all(r.source for r in table.rows)
    assert any(r.use == "reference" and r.min_mm == 11.5 for r in table.rows)
    assert all(i.max_mm < 11 for i in lr)


@pytest.mark.parametrize("body, header, message", [
    (GOOD, HEADER.replace("dose_basis,", ""), "missing column"),
    (GOOD.replace("7.5,9.5", "9.5,7.5"), HEADER, "above max_mm"),
    (GOOD.replace(",LR,", ",XR,"), HEADER, "muscle"),
    (GOOD.replace("derived", "rumoured"), HEADER, "status"),
    (GOOD.replace("per muscle", "per eye"), HEADER, "dose_basis"),
    (GOOD.replace(",20,,", ",20,25,"), HEADER, "one deviation"),
    (GOOD.replace(",20,,", ",twenty,,"), HEADER, "not a number"),
    (GOOD.replace(",20,,", ",nan,,"), HEADER, "not finite"),
    (GOOD.replace("test source", ""), HEADER, "source is empty"),
    (GOOD.replace(",exo,", ",hyper,"), HEADER, "deviation_kind"),
    (GOOD.replace("7.5,9.5", "7.5,"), HEADER, "max_mm is empty"),
    ("", HEADER, "no rows"),
])
def test_bad_tables_are_refused_with_a_clear_message(tmp_path, body, header, message):
    with pytest.raises(PineyeError, match=message):
        clinical.load_clinical_table(write_table(tmp_path, body, header))


def test_table_error_names_the_line_and_missing_file(tmp_path):
    p = write_table(tmp_path, "# a comment\n" + GOOD + GOOD.replace("7.5,9.5", "9,8"))
    with pytest.raises(PineyeError, match=r"line 4: min_mm = 9 is above"):
        clinical.load_clinical_table(p)
    with pytest.raises(PineyeError, match="does not exist"):
        clinical.load_clinical_table(tmp_path / "nope.csv")


def test_user_table_without_optional_columns_and_hull_of_sources(tmp_path):
    header = "procedure,muscle,deviation_kind,pd,min_mm,max_mm,source,dose_basis,status\n"
    body = ("unilateral recession,LR,exo,20,7.0,8.0,A,per muscle,published\n"
            "unilateral recession,LR,exo,20,7.5,9.0,B,per muscle,published\n")
    iv = intervals(clinical.load_clinical_table(write_table(tmp_path, body, header)))
    assert [(i.pd, i.min_mm, i.max_mm, i.sources) for i in iv] == [(20, 7.0, 9.0, ("A", "B"))]
    mixed = body.replace("7.5,9.0,B,per muscle", "7.5,9.0,B,per total mm")
    with pytest.raises(PineyeError, match="mix dose bases"):
        intervals(clinical.load_clinical_table(write_table(tmp_path, mixed, header, "m.csv")))


def test_interval_error_is_zero_inside_and_the_distance_outside():
    assert interval_error(8.0, 7.5, 9.5) == 0.0
    assert interval_error(7.5, 7.5, 9.5) == 0.0
    assert interval_error(7.0, 7.5, 9.5) == pytest.approx(0.5)
    assert interval_error(10.25, 7.5, 9.5) == pytest.approx(0.75)
    assert interval_error(6.0, 6.0, 6.0) == 0.0
    np.testing.assert_allclose(interval_error([7.0, 8.0, 10.0], [7.5, 7.5, 8.0], 9.5),
                               [0.5, 0.0, 0.5])
    with pytest.raises(ValueError, match="needs finite recessions and bounds"):
        interval_error(math.nan, 7.5, 9.5)
    with pytest.raises(ValueError, match="lower bound is above its upper bound"):
        interval_error(8.0, 9.5, 7.5)


# ----------------------------------------------------------------------------- validation


def test_validate_writes_csv_and_png_and_refuses_to_overwrite(tmp_path):
    result, paths = validation.run_validation(tmp_path, tone=TONE)
    assert {p.name for p in paths.values()} == {"validation.csv", "validation_curve.csv",
                                                "validation.png"}
    assert all(p.stat().st_size > 0 for p in paths.values())
    rows = read_rows(paths["validation.csv"])
    lr = [r for r in rows if r["muscle"] == "LR" and r["scored"] == "yes"]
    assert [float(r["pd_clinical"]) for r in lr] == [15, 20, 25]
    errors = []
    for r in lr:
        pred = float(r["predicted_mm"])
        # the prediction is the planner's r*
        assert pred == pytest.approx(planning.plan(float(r["pd_clinical"]), tone=TONE).recession_mm,
                                     abs=1e-8)  # the CSV's 8 decimals
        err = interval_error(pred, float(r["min_mm"]), float(r["max_mm"]))
        assert float(r["error_mm"]) == pytest.approx(err, abs=1e-8)
        errors.append(err)
    mean = result.mean_error("exo")
    assert mean == pytest.approx(np.mean(errors), abs=1e-8)  # CSV keeps 10 digits
    assert result.summary["exo"]["mean_error_in_range_mm"] == pytest.approx(mean)
    # the uncalibrated tone 0.10, LTI law, comitant pathology (cyclovertical share of the
    # eye's own position): 0.77 mm below the 15 PD interval (r* 6.74 mm), inside at 20 PD,
    # 0.08 mm above the 25 PD one (r* 10.08 mm; the whole command of gaze + offset gave
    # 0.67 / 0 / 0.21 mm; the former Hill/overacting model: 15 PD 0.1-0.2 mm short)
    assert 0.7 < errors[0] < 0.8 and errors[1] == 0.0 and 0.05 < errors[2] < 0.12
    # bilateral rows are informative only, at half the deviation
    bil = [r for r in rows if r["procedure"] == "bilateral recession"]
    assert bil and all(r["scored"] == "no" and float(r["pd_model"]) == float(r["pd_clinical"]) / 2
                       for r in bil)
    curve = read_rows(paths["validation_curve.csv"])
    exo = [float(r["recession_mm"]) for r in curve if r["kind"] == "exo"]
    assert len(exo) == 31 and all(b > a for a, b in zip(exo, exo[1:]))
    with pytest.raises(FileExistsError, match="validation.csv"):
        validation.run_validation(tmp_path, tone=TONE)


def test_validation_needs_lr_exotropia_intervals(tmp_path):
    body = "unilateral recession,MR,eso,10,,3.5,3.5,test,per muscle,published,validation,\n"
    table = clinical.load_clinical_table(write_table(tmp_path, body))
    with pytest.raises(ValueError, match="no validation intervals for unilateral LR"):
        validation.validate(table, tone=TONE, curve_pds={})


# ----------------------------------------------------------------------------- calibration


def test_calibration_is_reproducible_and_fits_only_the_tone(tmp_path):
    before_patient = arguments.resolve_patient(None).patient
    f_max = np.asarray(before_patient.f_max).copy()
    runs = []
    for k in range(2):
        target = tmp_path / f"calibration_{k}.json"
        result, paths = calibration.run_calibration(
            tmp_path / f"report_{k}", calibration_file=target, grid_step=0.05)
        assert paths["calibration.json"] == target
        runs.append((result, json.loads(target.read_text())))
    (r1, j1), (r2, j2) = runs
    assert r1.tone == r2.tone == j1["tone"] == j2["tone"]
    assert j1["fitted_parameters"] == ["tone"]
    lo, hi = calibration.TONE_BOUNDS
    assert lo <= r1.tone <= hi
    # the fit improves its objective and is the best of its grid
    assert r1.after.midpoint_objective_mm2 <= r1.before.midpoint_objective_mm2
    assert all(r1.after.midpoint_objective_mm2 <= ev.midpoint_objective_mm2 + 1e-12
               for ev in r1.scan)
    assert j1["after"]["mean_interval_error_mm"] <= j1["before"]["mean_interval_error_mm"]
    assert j1["before"]["tone"] == DEFAULT_TONE
    # the recorded recessions are the planner's at the fitted tone (the calibration's batch
    # and plan()'s compiled program are two converged solves of one problem: the same r* to
    # the regression tolerance, 1e-6 mm); the plant is unchanged
    p = planning.plan(20, tone=r1.tone)
    assert j1["after"]["recessions_mm"]["20"] == pytest.approx(p.recession_mm, abs=1e-6)
    np.testing.assert_array_equal(np.asarray(arguments.resolve_patient(None).patient.f_max), f_max)
    assert {"table", "sources", "method", "date", "pineye_version"} <= set(j1)
    assert (tmp_path / "report_0" / "calibration_scan.csv").is_file()
    # never overwritten without force
    with pytest.raises(FileExistsError, match="calibration_0.json"):
        calibration.run_calibration(calibration_file=tmp_path / "calibration_0.json")


def test_the_shipped_calibration_is_the_current_codes_optimum():
    """The shipped tone is what ``pineye calibrate`` finds on this code: the file's recorded
    doses are the planner's at that tone, and a step of 0.002 either way does not lower the
    objective. When a model change moves r*, this fails until the tone is recalibrated (and
    the README's figures rerun)."""
    from importlib import resources

    record = json.loads(resources.files("pineye.data").joinpath("calibration.json")
                        .read_text(encoding="utf-8"))
    tone = record["tone"]
    assert calibrations.default_tone() == tone
    pm = arguments.resolve_patient(None)
    ivs = calibration.calibration_intervals(clinical.load_clinical_table(None))
    here = calibration.evaluate_tone(tone, ivs, pm)
    recorded = record["after"]["recessions_mm"]
    for iv, r in zip(ivs, here.recessions_mm):
        assert r == pytest.approx(recorded[f"{iv.pd:g}"], abs=1e-4), iv.pd
    assert here.midpoint_objective_mm2 == pytest.approx(record["objective_after"], abs=1e-6)
    for step in (-0.002, 0.002):
        assert calibration.evaluate_tone(tone + step, ivs, pm).midpoint_objective_mm2 >= \
            here.midpoint_objective_mm2


def test_calibration_that_does_not_improve_is_not_written(tmp_path):
    # intervals wide enough that the uncalibrated model is already inside everywhere
    body = "".join(f"unilateral recession,LR,exo,{pd},,1.0,15.0,wide,per muscle,published,"
                   "validation,\n" for pd in (15, 25))
    table = write_table(tmp_path, body)
    target = tmp_path / "cal.json"
    report = tmp_path / "report"
    with pytest.raises(NoSolutionError, match="does not lower the mean interval error"):
        calibration.run_calibration(report, table=table, calibration_file=target,
                                    grid_step=0.14)
    assert not target.exists()
    assert not report.exists()  # a calibration that is not saved leaves no report either


# ----------------------------------------------------------------------------- myopia


def test_myopia_study_on_a_small_grid(tmp_path):
    result = myopia.run_myopia_study(tmp_path, pds=(15, 25), eyes=["emmetropic", "m9"],
                                     tone=TONE)
    for name in myopia.FILES:
        assert (tmp_path / name).stat().st_size > 0
    rows = {(r.eye, r.pd): r for r in result.rows}
    assert rows["emmetropic", 25].difference_to_emmetropic_mm == 0.0
    d = rows["-9 D", 25]
    assert d.difference_to_emmetropic_mm == pytest.approx(
        d.recession_mm - rows["emmetropic", 25].recession_mm)
    assert d.efficacy_pd_per_mm == pytest.approx(25 / d.recession_mm)
    assert d.axial_length_mm > rows["emmetropic", 25].axial_length_mm + 2.5  # ~0.35 mm/D
    # the longer eye needs more recession at 25 PD in this model
    assert d.recession_mm > rows["emmetropic", 25].recession_mm
    large = {r.eye: r for r in result.large_angle}
    emm, m9 = large["emmetropic"], large["-9 D"]
    assert emm.pd == 35 and emm.exceeds_cap and m9.exceeds_cap
    assert 0 < emm.residual_at_cap_pd < m9.residual_at_cap_pd
    # the emmetropic dose under-corrects the long eye by more than 1 PD; its own dose is
    # exact before rounding. At 35 PD the LTI dose curve is steep (the recessed LR near
    # slack): the 0.5 mm grid's 0.21 mm moves it 2.8 PD (Hill law: < 1 PD), so the rounded
    # residual is bounded by the grid, not by 1 PD
    assert m9.residual_with_emmetropic_dose_pd > 1.0
    assert m9.recession_mm > emm.recession_mm
    assert abs(m9.residual_uncapped_rounded_pd) < 4.0
    # the large-angle residuals are those of the eye the plan explains (its default,
    # comitant pathology), not of a force-ratio refit of the same deviation
    pm9 = arguments.resolve_patient(myopia.resolve_eyes(["m9"])[0].path)
    p35 = planning.plan(35, "exo", patient=pm9, tone=TONE)
    assert m9.residual_at_cap_pd == pytest.approx(p35.residual_at_cap.horizontal_pd, abs=1e-9)
    sim = planning.simulate(m9.uncapped_rounded_mm, 35, "exo", patient=pm9, tone=TONE,
                            cap_mm=m9.uncapped_rounded_mm)
    assert m9.residual_uncapped_rounded_pd == pytest.approx(sim.after.horizontal_pd, abs=1e-9)
    written = read_rows(tmp_path / "myopia_recessions.csv")
    assert len(written) == 4 and all(r["status"] == "ok" for r in written)
    with pytest.raises(FileExistsError, match="already exists"):
        myopia.run_myopia_study(tmp_path, pds=(15,), eyes=["emmetropic"], tone=TONE)


# ----------------------------------------------------------------------------- sensitivity


def test_sensitivity_tiny_design_writes_files_and_a_six_bar_tornado(tmp_path):
    result = sensitivity.run_sensitivity_study(tmp_path, pds=[25], eyes=["m9"], progress=False,
                                               tone=TONE)
    assert result.n_runs == 13 and result.n_failed == 0
    for name in sensitivity.FILES:
        assert (tmp_path / name).stat().st_size > 0
    assert (result.tornado_eye, result.tornado_pd) == ("-9 D", 25.0)
    assert len(result.tornado) == 6
    swings = [b.swing_mm for b in result.tornado]
    assert swings == sorted(swings, reverse=True) and swings[0] > 0.05
    runs = read_rows(tmp_path / "sensitivity_runs.csv")
    assert len(runs) == 13
    nominal = [r for r in runs if r["parameter"] == "nominal"]
    assert len(nominal) == 1 and float(nominal[0]["delta_mm"]) == 0.0
    r_nom = float(nominal[0]["recession_mm"])
    assert r_nom == pytest.approx(
        planning.plan(25, patient=sensitivity.resolve_eye("m9").path, tone=TONE).recession_mm,
        abs=1e-7)  # the CSV keeps 10 significant digits
    band = result.bands[0]
    halves = [0.5 * abs(b.high_delta_mm - b.low_delta_mm) for b in result.tornado]
    assert band.sd_rss_mm == pytest.approx(math.sqrt(sum(h * h for h in halves)))
    # the tornado figure itself: two bars per parameter
    fig, ax = figures.new_figure()
    figures.tornado(ax, [b.label for b in result.tornado], [b.low_delta_mm for b in result.tornado],
                    [b.high_delta_mm for b in result.tornado])
    assert len(ax.patches) == 12 and len(ax.get_yticklabels()) == 6


def test_perturbations_move_what_they_say_and_stay_physical():
    pm = arguments.resolve_patient(None)
    params = {p.name: p for p in sensitivity.load_parameters()}
    p0 = pm.patient
    big = sensitivity.perturbed(p0, params["eye_size"], +1)
    np.testing.assert_allclose(np.asarray(big.semi_axes), 1.04 * np.asarray(p0.semi_axes))
    np.testing.assert_array_equal(np.asarray(big.pulley), np.asarray(p0.pulley))
    sensitivity.check_patient(big)
    up = sensitivity.perturbed(p0, params["lr_pulley_vertical"], +1)
    assert float(up.pulley[0, 1] - p0.pulley[0, 1]) == pytest.approx(2e-3)
    back = sensitivity.perturbed(p0, params["lr_insertion_ap"], +1)
    assert float(back.insertion[0, 0]) < float(p0.insertion[0, 0])  # posterior
    sensitivity.check_patient(back)
    weak = sensitivity.perturbed(p0, params["antagonist_f_max"], -1, "exo")
    assert float(weak.f_max[1] / p0.f_max[1]) == pytest.approx(0.85)
    assert float(weak.f_max[0]) == float(p0.f_max[0])
    with pytest.raises(ValueError, match="reaches the LR pulley"):
        sensitivity.check_patient(p0.replace(pulley=p0.pulley.at[0].set(p0.insertion[0] * 1.01)))


def test_failed_runs_are_recorded_not_raised(tmp_path):
    params = tuple(p if p.name != "eye_size" else
                   sensitivity.SensitivityParameter(**{**p.__dict__, "sd": 0.6})
                   for p in sensitivity.load_parameters())
    result = sensitivity.run_sensitivity_study(tmp_path, pds=[20], eyes=["emmetropic"],
                                               progress=False, tone=TONE, parameters=params)
    failed = [r for r in result.runs if r.status != "ok"]
    assert {r.parameter for r in failed} == {"eye_size"} and len(failed) == 2
    assert all(r.status.startswith("invalid_geometry") and r.recession_mm is None for r in failed)
    rows = read_rows(tmp_path / "sensitivity_runs.csv")
    bad = [r for r in rows if r["parameter"] == "eye_size"]
    assert all(r["recession_mm"] == "" and r["delta_mm"] == "" for r in bad)
    assert not any("nan" in v.lower() for r in rows for k, v in r.items() if k != "status")
    bar = next(b for b in result.tornado if b.parameter == "eye_size")
    assert bar.swing_mm is None and result.tornado[-1] is bar
    assert result.bands[0].n_parameters == 5


# ----------------------------------------------------------------------------- CLI


def test_cli_bad_table_and_overwrite_exit_2(tmp_path, capsys):
    bad = write_table(tmp_path, GOOD.replace(",LR,", ",XR,"), name="bad.csv")
    assert cli.main(["validate", "--table", str(bad), "--out", str(tmp_path / "v")]) == 2
    assert "pineye validate: error:" in capsys.readouterr().err
    assert cli.main(["calibrate", "--table", str(bad), "--dry-run"]) == 2
    assert "muscle" in capsys.readouterr().err
    (tmp_path / "v").mkdir(exist_ok=True)
    (tmp_path / "v" / "validation.png").write_text("old")
    assert cli.main(["validate", "--out", str(tmp_path / "v")]) == 2
    assert "validation.png already exists" in capsys.readouterr().err
    assert (tmp_path / "v" / "validation.png").read_text() == "old"
    existing = tmp_path / "cal.json"
    existing.write_text("{}")
    assert cli.main(["calibrate", "--out", str(existing)]) == 2
    assert "already exists" in capsys.readouterr().err
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "sensitivity_runs.csv").write_text("old")
    assert cli.main(["study", "sensitivity", "--out", str(tmp_path / "s"), "--pd", "25",
                     "--eyes", "m9", "--no-progress"]) == 2
    assert "sensitivity_runs.csv already exists" in capsys.readouterr().err
    assert cli.main(["study", "myopia", "--out", str(tmp_path / "m"), "--step", "0"]) == 2
    assert "--step" in capsys.readouterr().err


def test_cli_sensitivity_prints_the_tornado(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["study", "sensitivity", "--out", str(out), "--pd", "25", "--eyes", "m9",
                     "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "tornado at -9 D, 25 PD" in text and "LR insertion (antero-posterior)" in text
    assert (out / "sensitivity_tornado.png").is_file()


def test_calibration_goes_where_the_user_says_and_plans_record_their_tone(tmp_path, monkeypatch):
    """calibrate never writes into the installed package: by default into the user's config
    directory; a plan reads a calibration only when given it, and records the tone's source."""
    import importlib.resources as ir

    from pineye.surgery import calibrations, planning as pl
    from pineye.studies.calibration import write_calibration_file

    shipped = ir.files("pineye.data").joinpath("calibration.json").read_text()
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    assert calibrations.user_calibration_file() == tmp_path / "config" / "pineye" / "calibration.json"
    record = json.loads(shipped)
    record["tone"], record["date"] = 0.09, "test"
    own = tmp_path / "own.json"
    own.write_text(json.dumps(record))
    p_default = pl.plan(20, "exo")
    p_own = pl.plan(20, "exo", calibration=own)
    assert p_default.tone == json.loads(shipped)["tone"]
    assert p_default.tone_source.startswith("shipped calibration")
    assert p_own.tone == 0.09 and str(own) in p_own.tone_source
    assert p_own.recession_mm != p_default.recession_mm
    assert pl.plan(20, "exo", tone=0.1).tone_source == "given"
    with pytest.raises(InputError, match="not both"):
        pl.plan(20, "exo", tone=0.1, calibration=own)
    with pytest.raises(InputError, match="does not exist"):
        pl.plan(20, "exo", calibration=tmp_path / "missing.json")
    assert ir.files("pineye.data").joinpath("calibration.json").read_text() == shipped
    assert write_calibration_file.__defaults__[0] is None  # default target: the user's file
