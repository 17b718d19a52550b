"""Export of pineye patients to OpenSim and import of UPAT-style OpenSim eyes."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pineye.errors import InputError, PatientFileError
from pineye.interop.opensim import export_osim, import_osim, upat_v4_text
from pineye.model.patient import MUSCLES, SHIPPED_PATIENTS_DIR, load_patient, load_patient_text

UPAT = upat_v4_text()


def test_upat_v4_imports_and_loads():
    urdf = import_osim(UPAT)
    pm = load_patient_text(urdf, pulleys="fixed")
    spec = pm.spec
    assert spec.side == "right"
    assert spec.semi_axes_m == (0.012, 0.012, 0.012)
    lr = spec.muscles[0]
    np.testing.assert_allclose(lr.origin, [-0.034, 0.0006, -0.013])
    np.testing.assert_allclose(lr.insertion, [0.0065, 0.0, 0.0101])
    assert lr.f_max_n == pytest.approx(1.471)
    assert spec.orbital_k_linear == pytest.approx(2.225e-3, rel=1e-12)
    assert spec.orbital_k_cubic == pytest.approx(34.5297e-4, rel=1e-12)
    assert all(m.pulley_gain == 0 for m in spec.muscles)
    assert "wrapping" in spec.description and "fixed" in spec.description
    # UPAT's insertions (0.0-1.0 mm off the 12 mm sphere) are kept; projected on request
    assert spec.insertions == "kept" and not np.any(pm.insertion_projection_m)
    projected = load_patient_text(import_osim(UPAT, project_insertions=True)).spec
    moved = max(np.linalg.norm(a.insertion - b.insertion) for a, b in zip(spec.muscles,
                                                                          projected.muscles))
    assert 0.9e-3 < moved < 1.05e-3


def test_upat_v4_imports_with_active_pulleys(tmp_path):
    out = tmp_path / "upat.urdf"
    import_osim(UPAT, out, active_pulleys=True)
    spec = load_patient(out).spec
    assert {m.name: (m.pulley_follows, m.pulley_gain) for m in spec.muscles}["IO"] == ("IR", 0.5)
    with pytest.raises(FileExistsError, match="already exists"):
        import_osim(UPAT, out)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('name="r_Superior_Oblique"', 'name="r_Something"'), "no SO"),
    (lambda t: t.replace("<CustomJoint name=\"Right_Eye_Joint\">", "<BallJoint name=\"Right_Eye_Joint\">")
     .replace("</CustomJoint>\n\t\t\t\t<CustomJoint name=\"Left", "</BallJoint>\n\t\t\t\t<CustomJoint name=\"Left"),
     "BallJoint"),
    (lambda t: t.replace("<axis>0 1 0</axis>", "<axis>0 0 1</axis>", 1), "rotations"),
    (lambda t: t.replace("<ignore_tendon_compliance>true", "<ignore_tendon_compliance>false", 1),
     "compliant tendon"),
    (lambda t: t.replace("<shallow_ascending_slope>2.3999999999999999", "<shallow_ascending_slope>3", 1),
     "shallow_ascending_slope"),
    (lambda t: t.replace("-0.002225*q-34.5297*0.0001*q^3", "-0.002225*q-0.001*q^5", 1),
     "linear plus cubic"),
    (lambda t: t.replace("-0.002225*q-34.5297", "-0.003*q-34.5297", 1), "differ"),
    (lambda t: t.replace("<length_units>meters", "<length_units>millimeters"), "units"),
    (lambda t: re.sub(r"<WrapObjectSet>.*?</WrapObjectSet>", "", t, count=1, flags=re.S),
     "WrapEllipsoid"),
    (lambda t: t[:5000], "well-formed"),
])
def test_import_names_what_it_cannot_carry(edit, message):
    with pytest.raises(PatientFileError, match=message):
        import_osim(edit(UPAT))


def test_import_left_eye_of_upat_has_no_muscles():
    with pytest.raises(PatientFileError, match="no LR, MR, SR, IR, SO, IO"):
        import_osim(UPAT, side="left")


def test_export_round_trips_through_import():
    # the Hill law (Millard2012 muscles) is what an import reads; the LTI law exports as
    # PathSprings, which carry no F_max or curves
    pm = load_patient(SHIPPED_PATIENTS_DIR / "myopic_-9D.urdf", pulleys="fixed", force_law="hill")
    back = load_patient_text(import_osim(export_osim(pm)), pulleys="fixed")
    p, q = pm.patient, back.patient
    for key in ("semi_axes", "origin", "pulley", "insertion", "f_max", "optimal_fibre_length",
                "tendon_slack_length", "orbital_k_linear", "orbital_k_cubic"):
        np.testing.assert_allclose(np.asarray(getattr(q, key)), np.asarray(getattr(p, key)),
                                   rtol=0, atol=5e-12, err_msg=key)  # 10 digits in the URDF
    assert float(np.max(np.abs(back.insertion_projection_m))) < 1e-11  # already on the sclera


def test_export_left_eye_names():
    from pineye.model.patient import mirrored, to_urdf

    spec = mirrored(load_patient().spec)
    text = export_osim(load_patient_text(to_urdf(spec), pulleys="fixed", force_law="hill"))
    assert "l_eye_add_abd" in text and "l_Lateral_Rectus" in text and "r_eye" not in text
    back = load_patient_text(import_osim(text, side="left"))
    assert back.side == "left"


def test_export_states_what_it_cannot_carry():
    text = export_osim(load_patient())  # active pulleys in pineye
    assert "ACTIVE in pineye" in text and "MovingPathPoint" in text and "no wrapping" in text
    assert "FIXED" in export_osim(load_patient(pulleys="fixed"))
    assert "ExpressionBasedBushingForce" in text and "log R" in text  # pineye's tissue law
    assert text.count("<ExpressionBasedCoordinateForce ") == 0
    assert export_osim(load_patient(), tissue="fick").count("<ExpressionBasedCoordinateForce ") == 3


def test_export_refuses_bad_input(tmp_path):
    pm = load_patient()
    with pytest.raises(InputError, match="activations"):
        export_osim(pm, activations=[0.1] * 5)
    with pytest.raises(InputError, match="activations"):
        export_osim(pm, activations=[np.nan] * 6)
    hill = load_patient(force_law="hill")
    with pytest.raises(InputError, match="passive force scale 1.2"):
        export_osim(hill.patient.replace(passive_scale=np.float64(1.2)))
    # the LTI law carries the passive scale in F_0(a) (the PathSprings' resting lengths)
    assert "PathSpring" in export_osim(pm.patient.replace(passive_scale=np.float64(1.2)))
    with pytest.raises(InputError, match="tissue"):
        export_osim(pm, tissue="helmholtz")
    with pytest.raises(InputError, match="PatientModel"):
        export_osim(42)


opensim = pytest.importorskip("opensim")


def test_exported_files_load_in_opensim(tmp_path):
    from pineye.interop.opensim import load_opensim_model

    for name in ("emmetropic.urdf", "myopic_-9D.urdf"):
        path = tmp_path / (name + ".osim")
        export_osim(load_patient(SHIPPED_PATIENTS_DIR / name, force_law="hill"), path,
                    activations=[0.1] * 6)
        model, state = load_opensim_model(path)
        assert model.getMuscles().getSize() == 6
        assert model.getCoordinateSet().getSize() == 3
        assert [model.getMuscles().get(i).getName() for i in range(6)][0] == "r_Lateral_Rectus"
    assert len(MUSCLES) == 6


def test_bundled_upat_loads_in_opensim():
    from pineye.interop.opensim import load_opensim_model

    model, _ = load_opensim_model(UPAT)
    assert model.getMuscles().getSize() == 6


def test_cli_export_and_import(tmp_path, capsys):
    from pineye.cli import main

    osim_file, urdf = tmp_path / "eye.osim", tmp_path / "eye.urdf"
    assert main(["export", "--osim", str(osim_file), "--activations", "zero",
                 "--force-law", "hill"]) == 0
    assert "<Millard2012EquilibriumMuscle" in osim_file.read_text()
    assert main(["import", "--osim", str(osim_file), "--out", str(urdf)]) == 0
    load_patient(urdf)
    assert main(["import", "--osim", str(osim_file), "--out", str(urdf)]) == 2  # exists
    assert main(["import", "--osim", str(osim_file), "--out", str(tmp_path / "l.urdf"),
                 "--side", "left"]) == 2
    assert "l_eye" in capsys.readouterr().err


def test_the_export_carries_the_force_law():
    """The LTI law exports as PathSprings (stiffness K, resting length L_p - F_0(a)/K), the
    Hill law as Millard2012 muscles; an import reads the latter and names the former."""
    from pineye.interop.opensim import export_osim, lti_resting_lengths
    from pineye.model.patient import load_patient

    pm = load_patient(force_law="lti")
    text = export_osim(pm, activations=[0.2] * 6)
    assert text.count("<PathSpring ") == 6 and "Millard2012EquilibriumMuscle" not in text
    L0 = lti_resting_lengths(pm.patient, [0.2] * 6)
    assert f"<resting_length>{float(L0[0])!r}</resting_length>" in text
    assert "<stiffness>13.11</stiffness>" in text
    assert text.count("<Millard2012EquilibriumMuscle ") == 0
    hill = export_osim(load_patient(force_law="hill"))
    assert hill.count("<Millard2012EquilibriumMuscle ") == 6 and "PathSpring" not in hill
    with pytest.raises(PatientFileError, match="PathSpring"):
        import_osim(text)


@pytest.mark.parametrize("paths", ["straight", "wrapped"])
def test_cli_export_is_the_api_export(tmp_path, paths):
    """``pineye export --osim F --paths P`` writes what the API writes for the same patient."""
    from pineye.cli import main
    from pineye.surgery.stepwise import healthy_activations

    out = tmp_path / f"{paths}.osim"
    assert main(["export", "--osim", str(out), "--paths", paths]) == 0
    pm = load_patient(pulleys="fixed", paths=paths)  # the CLI's defaults: fixed, LTI
    api = export_osim(pm, activations=np.asarray(healthy_activations(pm).activations))
    assert out.read_text(encoding="utf-8") == api
    assert ("PathWrap" in api) == (paths == "wrapped")
