"""A globe whose geometric centre is offset from its centre of rotation (issue 14, item 1-2):
the patient file, the pytree, every consumer of the sclera, the measured-centre option."""

import pineye.model  # noqa: F401  (float64 before any array exists)
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from pineye.errors import InputError, PatientFileError
from pineye.model import globe, variants
from pineye.model.insertions import recessed, recession_chord
from pineye.model.patient import (SHIPPED_PATIENTS_DIR, MUSCLES, load_patient, load_patient_text,
                                  mirrored, parse_patient_xml, to_urdf)
from pineye.model.physical import (CLEARANCE_GAZES_DEG, CLEARANCE_ROTATIONS, field_clearances,
                                   physical_problems)
from pineye.model.variants import generate_patient, measured_globe_centre

MM = 1e-3
C = np.array([0.8, 0.3, 2.2]) * MM  # an offset with every component non-zero


@pytest.fixture(scope="module")
def emm():
    return load_patient()


def _shifted(patient, c):
    """The same eye in a frame whose origin is the point -c of the old one: every point moved
    by c and the globe centre at c (the pivot moves, the anatomy does not)."""
    c = jnp.asarray(c)
    return patient.replace(globe_centre=c, origin=patient.origin + c,
                           pulley=patient.pulley + c, insertion=patient.insertion + c)


# ----------------------------------------------------------------------------- the file


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("refraction", [0.0, -9.0])
def test_round_trip_through_the_patient_file(side, refraction):
    spec = generate_patient(refraction, rotation_centre="measured", side=side)
    text = to_urdf(spec)
    back = parse_patient_xml(text)
    assert back.globe_centre_m == pytest.approx(spec.globe_centre_m, rel=1e-9, abs=1e-18)
    assert to_urdf(back) == text  # the file is its own fixed point
    pm = load_patient_text(text)
    np.testing.assert_allclose(np.asarray(pm.patient.globe_centre), spec.globe_centre_m,
                               rtol=1e-9, atol=0)
    assert float(np.max(np.abs(pm.insertion_projection_m))) < 1e-11  # already on the sclera
    assert 'centre_horizontal_m="' in text and "<origin xyz=" in text.split("<mass")[0]


def test_left_and_right_eyes_put_the_rotation_centre_nasally():
    right = generate_patient(-6.0, rotation_centre="measured")
    left = generate_patient(-6.0, rotation_centre="measured", side="left")
    assert to_urdf(left) == to_urdf(dataclasses.replace(mirrored(right),
                                                        description=left.description))
    nasal = {"right": -1.0, "left": 1.0}  # the nasal direction of z in each eye
    for spec in (right, left):
        pivot_from_centre = -np.asarray(spec.globe_centre_m)
        assert pivot_from_centre[2] * nasal[spec.side] > 0  # nasal
        assert pivot_from_centre[0] < 0  # posterior
        pm = load_patient_text(to_urdf(spec))
        ins = {m: np.asarray(pm.patient.insertion[MUSCLES.index(m)]) for m in ("LR", "MR")}
        # the MR insertion is nearer the pivot than the LR's (Clark & Demer's point) ...
        assert np.linalg.norm(ins["MR"]) < np.linalg.norm(ins["LR"])
        # ... and both lie on the sclera about the geometric centre
        for p in ins.values():
            assert abs(float(globe.radial_distance_to_surface(
                np.asarray(spec.semi_axes_m), p, np.asarray(spec.globe_centre_m)))) < 1e-11


@pytest.mark.parametrize("name", sorted(variants.SHIPPED_VARIANTS))
def test_zero_offset_reproduces_the_shipped_patients_byte_for_byte(name):
    shipped = (SHIPPED_PATIENTS_DIR / name).read_text()
    spec = generate_patient(variants.SHIPPED_VARIANTS[name], name=name.removesuffix(".urdf"),
                            rotation_centre="geometric")
    assert spec.globe_centre_m == (0.0, 0.0, 0.0)
    assert to_urdf(spec) == shipped
    assert to_urdf(dataclasses.replace(spec, globe_centre_m=(0.0, -0.0, 0.0))) == shipped
    assert parse_patient_xml(shipped).globe_centre_m == (0.0, 0.0, 0.0)
    assert "centre_" not in shipped


@pytest.mark.parametrize("attrs, message", [
    ('centre_axial_m="0.01"', "from its centre of rotation"),
    ('centre_horizontal_m="two"', "not a number"),
    ('centre_vertical_m="nan"', "not finite"),
])
def test_bad_centres_in_the_file_are_patient_file_errors(attrs, message):
    text = (SHIPPED_PATIENTS_DIR / "emmetropic.urdf").read_text()
    text = text.replace('horizontal_m="0.012"/>', f'horizontal_m="0.012" {attrs}/>')
    with pytest.raises(PatientFileError, match=message):
        load_patient_text(text)


# ----------------------------------------------------------------------------- the sclera


def test_sclera_helpers_are_translation_covariant():
    semi = jnp.array([13.0, 12.5, 12.2]) * MM
    p = jnp.array([3.0, -4.0, 11.5]) * MM
    toward = jnp.array([-14.0, -1.0, 16.0]) * MM
    c = jnp.asarray(C)
    assert float(globe.surface_ratio(semi, p + c, c)) == pytest.approx(
        float(globe.surface_ratio(semi, p)), rel=1e-14)
    np.testing.assert_allclose(globe.project_radially(semi, p + c, c),
                               globe.project_radially(semi, p) + c, rtol=0, atol=1e-17)
    on = globe.project_radially(semi, p)
    moved = globe.recess_along_sclera(semi, on + c, toward + c, 5 * MM, c)
    np.testing.assert_allclose(moved, globe.recess_along_sclera(semi, on, toward, 5 * MM) + c,
                               rtol=0, atol=1e-16)
    assert float(globe.arc_between(semi, on + c, toward + c, moved, c)) == pytest.approx(5 * MM,
                                                                                       rel=1e-10)
    # the plane of a recession holds the geometric centre, not the origin
    u, v = globe.plane_section(on + c, toward + c, c)
    n = np.cross(u, v)
    assert abs(float(np.dot(n, moved - c))) < 1e-16


def test_recession_and_perturbations_respect_the_centre(emm):
    p = emm.patient
    q = _shifted(p, C)
    assert physical_problems(q)[0] is None
    mask = jnp.eye(6)[0]
    np.testing.assert_allclose(recessed(q, mask, 6 * MM).insertion,
                               recessed(p, mask, 6 * MM).insertion + C, rtol=0, atol=1e-16)
    assert float(recession_chord(q, mask, 6 * MM)) == pytest.approx(
        float(recession_chord(p, mask, 6 * MM)), rel=1e-12)
    # a centre stated without moving the globe puts the insertions off the sclera
    assert "off the sclera" in physical_problems(p.replace(globe_centre=jnp.asarray(C)))[0]
    from pineye.model.perturbations import PARAMETER_NAMES, perturbed_patient

    deltas = jnp.zeros(len(PARAMETER_NAMES)).at[PARAMETER_NAMES.index("eye_size")].set(0.04)
    for eye in (p, q):
        grown = perturbed_patient(eye, deltas, mask, jnp.eye(6)[1])
        assert physical_problems(grown)[0] is None  # on the grown sclera about its centre
    np.testing.assert_allclose(perturbed_patient(q, deltas, mask, jnp.eye(6)[1]).insertion,
                               perturbed_patient(p, deltas, mask, jnp.eye(6)[1]).insertion + C,
                               rtol=0, atol=1e-16)


def test_clearance_is_measured_from_the_turned_globe_about_its_centre():
    semi = np.full(3, 12 * MM)
    point = np.array([-5.0, 3.0, 16.0]) * MM
    got = field_clearances(semi, point, C)
    for k, gaze in enumerate(CLEARANCE_GAZES_DEG):
        in_globe = point @ CLEARANCE_ROTATIONS[k]
        want = np.linalg.norm(in_globe - C) - 12 * MM
        assert got[k] == pytest.approx(want, abs=1e-15), gaze
    # the same point seen with a joint at the centre differs once the globe turns
    assert not np.allclose(got, field_clearances(semi, point - C))


def test_the_loader_projects_from_the_geometric_centre():
    spec = generate_patient(0.0, rotation_centre="measured")
    c = np.asarray(spec.globe_centre_m)
    lr = spec.muscles[0]
    out = c + (lr.insertion - c) * (12.5 / 12.0)  # 0.5 mm outside, radially from c
    bad = dataclasses.replace(spec, muscles=(dataclasses.replace(lr, insertion=out),)
                              + spec.muscles[1:])
    pm = load_patient_text(to_urdf(bad))
    assert pm.insertion_projection_m[0] == pytest.approx(0.5 * MM, rel=1e-6)
    np.testing.assert_allclose(np.asarray(pm.patient.insertion[0]), lr.insertion, atol=1e-12)


# ----------------------------------------------------------------------------- the generator


def test_limbus_arc_rules_are_about_the_geometric_centre():
    geo = generate_patient(-9.0, insertion_mm={"LR": 6.47, "MR": 5.22})
    meas = generate_patient(-9.0, insertion_mm={"LR": 6.47, "MR": 5.22},
                            rotation_centre="measured")
    c = np.asarray(meas.globe_centre_m)
    pts = np.array([m.insertion for m in meas.muscles])
    np.testing.assert_allclose(pts - c, [m.insertion for m in geo.muscles], rtol=0, atol=1e-17)
    arcs = variants.limbus_arc_distance(meas.semi_axes_m, pts, centre=c)
    np.testing.assert_allclose(arcs[:2] / MM, [6.47, 5.22], atol=1e-9)
    np.testing.assert_allclose(arcs, variants.limbus_arc_distance(geo.semi_axes_m,
                                                                  pts - c), rtol=1e-12)
    placed = variants.place_insertions(pts[:2], meas.semi_axes_m, [6.0 * MM, 6.0 * MM], centre=c)
    np.testing.assert_allclose(variants.limbus_arc_distance(meas.semi_axes_m, placed, centre=c),
                               6.0 * MM, rtol=1e-10)
    old, new = (12 * MM,) * 3, meas.semi_axes_m
    ref = variants.reference_muscles()
    carried = variants.carry_insertions([m.insertion + c for m in ref], old, new, centre=c)
    np.testing.assert_allclose(carried - c, variants.carry_insertions(
        [m.insertion for m in ref], old, new), rtol=0, atol=1e-17)


def test_measured_centre_follows_the_data_file():
    d = variants.myopic_anatomy()["rotation_centre"]
    c0 = measured_globe_centre(0.0)
    assert c0 / MM == pytest.approx([d["posterior_offset_mm"]["value"], 0.0,
                                     d["nasal_offset_mm"]["value"]])
    slope = (measured_globe_centre(3.0) - c0) / 3.0 / MM
    assert slope[0] == pytest.approx(d["posterior_offset_mm_per_mm_axial_length"]["value"])
    # the derived slope: the centre of rotation's distance behind the apex minus the
    # geometric centre's (half the axial length)
    assert slope[0] == pytest.approx(
        d["apex_to_centre_of_rotation_mm_per_mm_axial_length"]["value"] - 0.5)
    spec = generate_patient(-9.0, rotation_centre="measured")
    grow = 2 * (spec.semi_axes_m[0] - 12 * MM) / MM
    assert spec.globe_centre_m == pytest.approx(tuple(measured_globe_centre(grow)), abs=1e-18)
    # the globe keeps its place in the orbit: every point translated by the same offset
    plain = generate_patient(-9.0)
    for m0, m in zip(plain.muscles, spec.muscles):
        for k in ("origin", "pulley", "insertion"):
            np.testing.assert_allclose(getattr(m, k) - getattr(m0, k), spec.globe_centre_m,
                                       rtol=0, atol=1e-17)
        assert m.optimal_fibre_length_m == m0.optimal_fibre_length_m
    with pytest.raises(InputError, match="rotation_centre"):
        generate_patient(-9.0, rotation_centre="orbit")


def test_opensim_export_places_the_globe_at_its_centre():
    from pineye.interop.opensim import export_osim, import_osim

    for side in ("right", "left"):
        spec = generate_patient(-9.0, rotation_centre="measured", side=side)
        pm = load_patient_text(to_urdf(spec), pulleys="fixed", force_law="hill")
        text = export_osim(pm)
        want = " ".join(repr(float(v)) for v in np.asarray(pm.patient.globe_centre))
        assert f"<translation>{want}</translation>" in text
        assert f"<mass_center>{want}</mass_center>" in text
        back = load_patient_text(import_osim(text, side=side), pulleys="fixed")
        np.testing.assert_allclose(back.patient.globe_centre, pm.patient.globe_centre,
                                   rtol=1e-9, atol=0)
        np.testing.assert_allclose(back.patient.insertion, pm.patient.insertion, atol=5e-12)
    assert "<translation>0 0 0</translation>" in export_osim(load_patient())


def test_cli_patient_rotation_centre(tmp_path, capsys):
    from pineye import cli

    out = tmp_path / "p.urdf"
    assert cli.main(["patient", "--refraction", "-9", "--rotation-centre", "measured",
                     "--side", "left", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "2.20 mm nasal" in said and "posterior" in said
    spec = load_patient(out).spec
    assert spec.globe_centre_m[2] < 0 and spec.side == "left"


def test_left_and_right_eyes_with_a_measured_centre_plan_the_same_dose():
    """Mirror symmetry through the whole pipeline (recession plane about the geometric
    centre, equilibrium about the joint): the left eye's r* is the right eye's."""
    from pineye.surgery import planning

    doses = {}
    for side in ("right", "left"):
        pm = load_patient_text(to_urdf(generate_patient(-9.0, rotation_centre="measured",
                                                        side=side)))
        doses[side] = planning.plan(15.0, "exo", patient=pm, cap_mm=20.0).recession_mm
    geometric = planning.plan(15.0, "exo", patient=load_patient_text(to_urdf(
        generate_patient(-9.0))), cap_mm=20.0).recession_mm
    assert doses["left"] == pytest.approx(doses["right"], abs=1e-6)
    assert abs(doses["right"] - geometric) > 0.1  # the pivot matters
