import re

import numpy as np
import pytest

from pineye.model.globe import surface_ratio
from pineye.model.patient import DEFAULT_PATIENT_FILE, INSERTION_TOLERANCE_M, MUSCLES, load_patient, load_patient_text, mirrored, parse_patient_xml, to_urdf

from pineye.model.variants import reference_spec
from pineye.errors import PatientFileError

TEXT = DEFAULT_PATIENT_FILE.read_text()
# The reference eye as its source gives it: insertions 0-1 mm off the 12 mm sphere.
RAW_TEXT = to_urdf(reference_spec())


def load(text):
    return load_patient_text(text, where="test patient")


def test_default_patient_loads_with_every_frame(patient_model):
    model = patient_model.model
    assert model.nq == 4 and model.nv == 3
    for m in MUSCLES:
        for suffix in ("insertion", "origin", "pulley"):
            fid = model.getFrameId(f"{m}_{suffix}")
            assert fid < len(model.frames), f"{m}_{suffix} missing"
        parent = model.frames[model.getFrameId(f"{m}_origin")].parentJoint
        assert parent == 0  # orbit-fixed: on the universe
        assert model.frames[model.getFrameId(f"{m}_insertion")].parentJoint == 1


def test_insertions_are_projected_onto_the_sclera():
    patient_model = load(RAW_TEXT)
    p = patient_model.patient
    assert np.allclose(np.asarray(surface_ratio(p.semi_axes, p.insertion)), 1.0, atol=1e-14)
    # The reference insertions sit 0-1.03 mm off the 12 mm sphere (MR farthest).
    offsets_mm = patient_model.insertion_projection_m * 1e3
    assert offsets_mm.max() == pytest.approx(1.023, abs=2e-3)
    assert np.all(np.abs(offsets_mm) < INSERTION_TOLERANCE_M * 1e3)
    # Projection is radial: the direction from the centre is kept.
    spec = patient_model.spec
    for i, m in enumerate(spec.muscles):
        raw = m.insertion / np.linalg.norm(m.insertion)
        new = np.asarray(p.insertion[i]) / np.linalg.norm(np.asarray(p.insertion[i]))
        assert np.allclose(raw, new, atol=1e-15)


def test_pinocchio_frames_carry_the_projected_insertions(patient_model):
    model, p = patient_model.model, patient_model.patient
    for i, m in enumerate(MUSCLES):
        t = model.frames[model.getFrameId(f"{m}_insertion")].placement.translation
        assert np.allclose(t, np.asarray(p.insertion[i]), atol=1e-15)


def test_urdf_round_trip():
    for text in (TEXT, RAW_TEXT):
        assert to_urdf(parse_patient_xml(text)) == text


def _drop_muscle(text, name):
    return re.sub(rf'  <pineye:muscle name="{name}".*?</pineye:muscle>\n', "", text, flags=re.S)


def test_missing_muscle():
    with pytest.raises(PatientFileError, match="missing muscle.*SO"):
        load(_drop_muscle(TEXT, "SO"))


def test_duplicated_muscle():
    block = re.search(r'  <pineye:muscle name="LR".*?</pineye:muscle>\n', TEXT, flags=re.S)[0]
    with pytest.raises(PatientFileError, match="LR is defined twice"):
        load(TEXT.replace(block, block + block))


def test_malformed_xml():
    with pytest.raises(PatientFileError, match="not well-formed XML"):
        load(TEXT[:-30])


def test_insertion_far_from_the_globe():
    bad = RAW_TEXT.replace('<origin xyz="0.0065 0 0.0101"', '<origin xyz="0.0085 0 0.0131"')
    assert bad != RAW_TEXT
    with pytest.raises(PatientFileError, match="LR insertion is .* from the sclera"):
        load(bad)


def test_non_positive_force_and_lengths():
    with pytest.raises(PatientFileError, match="f_max must be positive"):
        load(TEXT.replace('f_max="1.471"', 'f_max="-1.471"'))
    with pytest.raises(PatientFileError, match="tendon_slack_length must be positive"):
        load(TEXT.replace('tendon_slack_length="0.0084"', 'tendon_slack_length="0"'))
    with pytest.raises(PatientFileError, match="semi-axis must be positive"):
        load(TEXT.replace('axial_m="0.012"', 'axial_m="-0.012"'))
    with pytest.raises(PatientFileError, match="outside the human range"):
        load(TEXT.replace('axial_m="0.012"', 'axial_m="12"'))


def test_fibre_length_outside_curve_range():
    # A 30 mm LR tendon leaves (51.3 - 30) / 48.98 = 0.43 l_opt: below the active range.
    with pytest.raises(PatientFileError, match="LR fibre length 0.43[0-9] l_opt is outside the force-length curves"):
        load(TEXT.replace('tendon_slack_length="0.0084"', 'tendon_slack_length="0.030"'))


def test_not_a_number():
    with pytest.raises(PatientFileError, match="not a number"):
        load(TEXT.replace('f_max="1.471"', 'f_max="strong"'))


@pytest.mark.parametrize("value", ["1_000", "0x1p3", " 1e999", "1e9999", "abc"])
def test_numbers_only_in_the_xml_syntax(value):
    # Python's float() reads "1_000" as 1000; XML Schema numbers have no underscores.
    with pytest.raises(PatientFileError, match="k_linear=.*is not (a number|finite)"):
        load(TEXT.replace('k_linear="0.002225"', f'k_linear="{value}"'))


@pytest.mark.parametrize("attr, value", [("ixy", "1e999"), ("ixy", "0x1p3"), ("ixx", "abc"),
                                         ("iyz", "nan"), ("izz", "1_000")])
def test_urdf_numbers_pinocchio_would_read_as_zero_are_refused(attr, value, capfd):
    # urdfdom prints "inertia element ixy is not a valid double" and goes on with 0.
    old = re.search(f'{attr}="[^"]*"', TEXT).group(0)
    with pytest.raises(PatientFileError, match=f"<inertia> {attr}: (expected 1 finite numbers|.* is not a list of numbers)"):
        load(TEXT.replace(old, f'{attr}="{value}"', 1))
    rpy = TEXT.replace('rpy="0 0 0"', 'rpy="0 abc 0"', 1)
    with pytest.raises(PatientFileError, match="<origin> rpy: .* is not a list of numbers"):
        load(rpy)
    assert "not a valid double" not in capfd.readouterr().err  # refused before Pinocchio


def test_unreadable_file(tmp_path):
    with pytest.raises(PatientFileError, match="does not exist"):
        load_patient(tmp_path / "nope.urdf")
    binary = tmp_path / "bin.urdf"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PatientFileError, match="is not UTF-8 text"):
        load_patient(binary)


def test_left_eye_is_the_mirror_image():
    spec = parse_patient_xml(TEXT)
    left = load(to_urdf(mirrored(spec)))
    assert left.side == "left"
    right = load(TEXT)
    flip = np.array([1.0, 1.0, -1.0])
    assert np.allclose(np.asarray(left.patient.insertion), np.asarray(right.patient.insertion) * flip)
    assert float(left.patient.side) == -1.0


def test_names_and_sources_with_xml_characters_round_trip():
    import dataclasses

    spec = dataclasses.replace(parse_patient_xml(TEXT), description='Mr "A" & <B>',
                               globe_mass_kg=0.008)
    text = to_urdf(spec)
    back = parse_patient_xml(text)
    assert back.description == 'Mr "A" & <B>' and back.globe_mass_kg == 0.008
    assert to_urdf(back) == text
