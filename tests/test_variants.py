"""Patient-specific globes: Atchison growth, insertion carrying, shipped variants, bad input."""

import dataclasses
import json
import math

import pineye.model  # noqa: F401  (switches JAX to float64 before any array exists)
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from pineye.model import globe, variants
from pineye.model.patient import SHIPPED_PATIENTS_DIR, load_patient, load_patient_text, mirrored, parse_patient_xml, to_urdf
from pineye.model.variants import generate_patient, myopic_semi_axes, regenerate_shipped_variants, semi_axes_from_axial_length, write_patient_file
from pineye.errors import PatientFileError

MM = 1e-3
RULES = ("arc", "scaled")
# -14 D: the most myopic globe this orbit holds over the +-30 deg field (see below).
REFRACTIONS = (0.0, -3.0, -6.0, -9.0, -14.0, 6.0)
SHIPPED = ("emmetropic.urdf", "myopic_-3D.urdf", "myopic_-6D.urdf", "myopic_-9D.urdf")
# Atchison et al. 2004, full dimensions (mm per dioptre of myopia), written out here on
# purpose: the test checks the data file too.
LENGTH, HEIGHT, WIDTH = 0.35, 0.19, 0.10


def insertions(spec):
    return np.array([m.insertion for m in spec.muscles])


def reference_projected():
    ref = variants.reference_spec()
    return np.asarray(globe.project_radially(np.asarray(ref.semi_axes_m), insertions(ref)))


@pytest.fixture(scope="module")
def specs():
    return {(r, rule): generate_patient(r, insertions=rule) for r in REFRACTIONS for rule in RULES}


# ----------------------------------------------------------------------------- emmetropic


@pytest.mark.parametrize("refraction", [0.0, -0.0])
def test_refraction_zero_reproduces_the_shipped_emmetropic_file(refraction):
    shipped = (SHIPPED_PATIENTS_DIR / "emmetropic.urdf").read_text()
    assert to_urdf(generate_patient(refraction)) == shipped
    # the other rule gives the same eye (only the recorded rule differs)
    scaled = generate_patient(refraction, insertions="scaled")
    assert np.array_equal(insertions(scaled), insertions(generate_patient(refraction)))
    assert scaled.semi_axes_m == generate_patient(refraction).semi_axes_m


def test_emmetropic_is_the_reference_eye():
    ref = variants.reference_spec()
    spec = generate_patient(0.0)
    assert spec.semi_axes_m == ref.semi_axes_m
    assert spec.globe_mass_kg == ref.globe_mass_kg
    # the insertions are, to the bit, the loader's radial projection of the reference ones
    assert np.array_equal(insertions(spec), reference_projected())
    # and both files load into the same eye (to the 10 digits of the file format)
    a = load_patient_text(to_urdf(ref)).patient
    b = load_patient().patient
    for name in ("semi_axes", "origin", "pulley", "insertion", "f_max", "optimal_fibre_length",
                 "tendon_slack_length", "pulley_coupling", "passive_scale", "orbital_k_linear",
                 "orbital_k_cubic", "side"):
        np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)),
                                   rtol=0, atol=1e-11, err_msg=name)


@pytest.mark.parametrize("rule", RULES)
def test_a_tiny_refraction_is_a_tiny_change(rule):
    """The carrying rules are continuous at the reference globe (no hidden special case)."""
    p = insertions(generate_patient(-1e-6, insertions=rule))
    assert np.max(np.abs(p - reference_projected())) < 1e-9


# ----------------------------------------------------------------------------- semi-axes


def test_growth_data_file_has_rates_sources_and_intervals():
    data = variants.atchison_growth()
    assert "Atchison" in data["_source"] and "2004" in data["_source"]
    for key, value, ci in (("length_mm_per_d", LENGTH, (0.28, 0.40)),
                           ("height_mm_per_d", HEIGHT, (0.09, 0.29)),
                           ("width_mm_per_d", WIDTH, (0.01, 0.20))):
        assert data[key]["value"] == value
        assert tuple(data[key]["ci95"]) == ci
    json.dumps(data)


@settings(deadline=None, max_examples=60)
@given(refraction=st.floats(-15.0, 6.0))
def test_semi_axes_grow_at_half_the_atchison_rates(refraction):
    a, b, c = myopic_semi_axes(refraction)
    myopia = -refraction
    assert a == pytest.approx(12 * MM + 0.5 * LENGTH * MM * myopia, rel=0, abs=1e-15)
    assert b == pytest.approx(12 * MM + 0.5 * HEIGHT * MM * myopia, rel=0, abs=1e-15)
    assert c == pytest.approx(12 * MM + 0.5 * WIDTH * MM * myopia, rel=0, abs=1e-15)
    # full dimensions (diameters) grow at the published rates
    if refraction >= -14.0:
        a1, b1, c1 = myopic_semi_axes(refraction - 1.0)  # one more dioptre of myopia
        assert 2 * (a1 - a) / MM == pytest.approx(LENGTH, abs=1e-10)
        assert 2 * (b1 - b) / MM == pytest.approx(HEIGHT, abs=1e-10)
        assert 2 * (c1 - c) / MM == pytest.approx(WIDTH, abs=1e-10)


def test_shipped_semi_axes():
    expected = {0.0: (12.0, 12.0, 12.0), -3.0: (12.525, 12.285, 12.15),
                -6.0: (13.05, 12.57, 12.30), -9.0: (13.575, 12.855, 12.45)}
    for refraction, semi_mm in expected.items():
        np.testing.assert_allclose(np.array(myopic_semi_axes(refraction)) / MM, semi_mm,
                                   rtol=0, atol=1e-12)
    assert myopic_semi_axes(0.0) == (0.012, 0.012, 0.012)
    assert myopic_semi_axes(-9.0, base_radius_m=0.011)[0] == pytest.approx(0.011 + 9 * 0.175 * MM)


@settings(deadline=None, max_examples=30)
@given(refraction=st.floats(-15.0, 6.0))
def test_axial_length_gives_the_same_globe_as_its_refraction(refraction):
    length_mm = 24.0 - LENGTH * refraction
    np.testing.assert_allclose(semi_axes_from_axial_length(length_mm), myopic_semi_axes(refraction),
                               rtol=0, atol=1e-15)


def test_other_shape_inputs():
    assert generate_patient(axial_length_mm=24.0).semi_axes_m == (0.012, 0.012, 0.012)
    in_mm = generate_patient(semi_axes_mm=(13.0, 12.5, 12.2))
    in_m = generate_patient(semi_axes_m=(0.013, 0.0125, 0.0122))
    np.testing.assert_allclose(in_mm.semi_axes_m, in_m.semi_axes_m, rtol=1e-15)
    np.testing.assert_allclose(insertions(in_mm), insertions(in_m), rtol=0, atol=1e-15)
    assert in_m.name == "measured"
    minus9 = generate_patient(-9.0)
    by_length = generate_patient(axial_length_mm=27.15)
    np.testing.assert_allclose(by_length.semi_axes_m, minus9.semi_axes_m, rtol=0, atol=1e-15)
    np.testing.assert_allclose(insertions(by_length), insertions(minus9), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- insertions


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("refraction", REFRACTIONS)
def test_insertions_lie_on_the_sclera(specs, refraction, rule):
    spec = specs[(refraction, rule)]
    semi = np.asarray(spec.semi_axes_m)
    assert np.max(np.abs(np.asarray(globe.surface_ratio(semi, insertions(spec))) - 1.0)) < 1e-12
    # and after a round trip through the file (which the loader projects again)
    loaded = load_patient_text(to_urdf(spec))
    assert np.max(np.abs(loaded.insertion_projection_m)) < 1e-11  # file: 10 digits
    p = np.asarray(loaded.patient.insertion)
    assert np.max(np.abs(np.asarray(globe.surface_ratio(semi, p)) - 1.0)) < 1e-12


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("refraction", [-9.0, 6.0])
def test_orbit_fixed_points_and_mechanics_do_not_move(specs, refraction, rule):
    ref, spec = variants.reference_spec(), specs[(refraction, rule)]
    for m0, m in zip(ref.muscles, spec.muscles):
        assert np.array_equal(m.origin, m0.origin) and np.array_equal(m.pulley, m0.pulley)
        # l_opt is the one mechanical property the default (adapted muscles) changes;
        # tests/test_assumptions.py checks what it becomes.
        scalars = ("name", "f_max_n", "tendon_slack_length_m",
                   "pulley_follows", "pulley_gain", "source")
        assert [getattr(m, k) for k in scalars] == [getattr(m0, k) for k in scalars]
    unadapted = generate_patient(refraction, insertions=rule, muscles="reference")
    assert [m.optimal_fibre_length_m for m in unadapted.muscles] == [
        m.optimal_fibre_length_m for m in ref.muscles]
    assert (spec.orbital_k_linear, spec.orbital_k_cubic) == (ref.orbital_k_linear,
                                                             ref.orbital_k_cubic)


def test_scaled_rule_is_the_globe_scaling(specs):
    spec = specs[(-9.0, "scaled")]
    np.testing.assert_allclose(insertions(spec) / np.asarray(spec.semi_axes_m),
                               reference_projected() / 0.012, rtol=0, atol=1e-14)


def _limbus_arc_quad(semi, p, limbus_radius=variants.LIMBUS_RADIUS_M):
    """Independent limbus-to-point arc: bisection for the limbus, scipy quad for the arc."""
    w = np.array([0.0, p[1], p[2]]) / math.hypot(p[1], p[2])
    e = np.array([1.0, 0.0, 0.0])

    def point(phi):
        d = math.cos(phi) * e + math.sin(phi) * w
        return d / math.sqrt(np.sum((d / semi) ** 2))

    lo, hi = 0.0, math.pi / 2  # distance from the axis grows from 0 to the equator
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.dot(point(mid), w) < limbus_radius else (lo, mid)
    phi_limbus = 0.5 * (lo + hi)
    phi_p = math.atan2(np.dot(p, w), np.dot(p, e))
    h = 1e-6

    def speed(phi):  # central difference of the curve, O(h^2) ~ 1e-14 relative
        return np.linalg.norm(point(phi + h) - point(phi - h)) / (2 * h)

    return quad(speed, phi_limbus, phi_p, epsabs=1e-15, epsrel=1e-12, limit=200)[0]


def test_arc_rule_keeps_the_limbus_distance_on_the_same_meridian(specs):
    old = np.full(3, 12 * MM)
    p0 = reference_projected()
    before = variants.limbus_arc_distance(old, p0)
    # on the 12 mm sphere the arc is r * (polar angle - asin(R_L / r))
    polar = np.arctan2(np.hypot(p0[:, 1], p0[:, 2]), p0[:, 0])
    np.testing.assert_allclose(before, 12 * MM * (polar - np.arcsin(5.85 / 12)), rtol=1e-13)
    for refraction in (-3.0, -9.0, -14.0, 6.0):
        spec = specs[(refraction, "arc")]
        semi, p = np.asarray(spec.semi_axes_m), insertions(spec)
        np.testing.assert_allclose(variants.limbus_arc_distance(semi, p), before, rtol=0,
                                   atol=1e-13)
        if refraction == -9.0:
            independent = [_limbus_arc_quad(semi, q) for q in p]
            np.testing.assert_allclose(independent, before, rtol=0, atol=1e-10)
        # same meridian: the azimuth about the axial axis is kept
        np.testing.assert_allclose(np.arctan2(p[:, 1], p[:, 2]), np.arctan2(p0[:, 1], p0[:, 2]),
                                   atol=1e-13)
    # scaling, in contrast, moves the insertions away from the limbus in a myopic eye
    scaled = specs[(-9.0, "scaled")]
    grown = variants.limbus_arc_distance(np.asarray(scaled.semi_axes_m), insertions(scaled)) - before
    assert np.all(grown > 0.4 * MM)


@settings(deadline=None, max_examples=15)
@given(refraction=st.floats(-14.0, 6.0), rule=st.sampled_from(RULES))
def test_any_refraction_gives_a_valid_patient(refraction, rule):
    spec = generate_patient(refraction, insertions=rule)
    semi = np.asarray(spec.semi_axes_m)
    assert np.max(np.abs(np.asarray(globe.surface_ratio(semi, insertions(spec))) - 1.0)) < 1e-12
    if rule == "arc":
        np.testing.assert_allclose(variants.limbus_arc_distance(semi, insertions(spec)),
                                   variants.limbus_arc_distance(np.full(3, 12 * MM),
                                                                reference_projected()),
                                   rtol=0, atol=1e-13)


def test_left_eye_is_the_mirrored_right_eye():
    right = generate_patient(-6.0)
    left = generate_patient(-6.0, side="left")
    assert left.side == "left"
    assert to_urdf(left).replace("Left eye", "Right eye") == to_urdf(mirrored(right))
    load_patient_text(to_urdf(left))


# ----------------------------------------------------------------------------- files


def test_shipped_variants_are_regenerated_byte_for_byte(tmp_path):
    written = regenerate_shipped_variants(tmp_path)
    assert sorted(written) == sorted(SHIPPED)
    for name in SHIPPED:
        assert (tmp_path / name).read_bytes() == (SHIPPED_PATIENTS_DIR / name).read_bytes(), name
        model = load_patient(SHIPPED_PATIENTS_DIR / name)
        refraction = variants.SHIPPED_VARIANTS[name]
        np.testing.assert_allclose(model.spec.semi_axes_m, myopic_semi_axes(refraction),
                                   rtol=1e-12)
        assert model.name == name.removesuffix(".urdf")
        text = (SHIPPED_PATIENTS_DIR / name).read_text()
        assert to_urdf(parse_patient_xml(text)) == text  # the file says all the spec says


def test_write_patient_file_refuses_to_overwrite(tmp_path):
    path = tmp_path / "eye.urdf"
    spec = generate_patient(-3.0)
    assert write_patient_file(spec, path) == path
    assert path.read_text() == to_urdf(spec)
    other = generate_patient(-6.0)
    with pytest.raises(FileExistsError, match="already exists.*force=True"):
        write_patient_file(other, path)
    assert path.read_text() == to_urdf(spec)
    write_patient_file(other, path, force=True)
    assert path.read_text() == to_urdf(other)


def test_write_patient_file_validates_before_writing(tmp_path):
    spec = generate_patient(-3.0)
    lr = spec.muscles[0]
    bad = dataclasses.replace(spec, muscles=(dataclasses.replace(lr, insertion=lr.insertion * 1.5),)
                              + spec.muscles[1:])
    path = tmp_path / "bad.urdf"
    with pytest.raises(PatientFileError, match="LR insertion"):
        write_patient_file(bad, path)
    assert not path.exists()


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("kwargs, message", [
    (dict(refraction_d=-40.0), r"refraction -40.00 D is outside the supported range -15 to \+6 D"),
    (dict(refraction_d=20.0), r"refraction \+20.00 D is outside the supported range"),
    (dict(refraction_d=float("nan")), "refraction_d must be finite"),
    (dict(refraction_d=float("-inf")), "refraction_d must be finite"),
    (dict(refraction_d="minus three"), "refraction_d must be a number"),
    (dict(semi_axes_m=(0.012, 0.0, 0.012)), "vertical semi-axis must be positive"),
    (dict(semi_axes_m=(-0.012, 0.012, 0.012)), "axial semi-axis must be positive"),
    (dict(semi_axes_mm=(12.0, 12.0, float("nan"))), "horizontal semi-axis must be finite"),
    (dict(semi_axes_m=(12.0, 12.0, 12.0)), "outside the human range.*metres"),
    (dict(semi_axes_mm=(24.0, 24.0, 24.0)), "outside the human range.*not diameters"),
    (dict(semi_axes_mm=(5.0, 12.0, 12.0)), "axial semi-axis 5 mm is outside the human range"),
    (dict(semi_axes_mm=(12.0, 12.0)), "three numbers"),
    (dict(axial_length_mm=0.024), "axial length 0.024 mm is outside the supported range"),
    (dict(axial_length_mm=-24.0), "axial_length_mm must be positive"),
    (dict(axial_length_mm=40.0), "outside the supported range 21.90-29.25 mm"),
    (dict(refraction_d=-3.0, axial_length_mm=27.0), "give the globe shape once"),
    (dict(semi_axes_m=(0.013, 0.012, 0.012), semi_axes_mm=(13, 12, 12)), "give the globe shape once"),
    (dict(insertions="radial"), "insertions must be one of 'arc', 'scaled'"),
    (dict(side="both"), "side must be 'right' or 'left'"),
    (dict(name='eye" evil="1'), "name must be"),
])
def test_bad_input_is_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        generate_patient(**kwargs)


def test_myopic_semi_axes_checks_its_input():
    with pytest.raises(ValueError, match="outside the supported range"):
        myopic_semi_axes(-15.5)
    with pytest.raises(ValueError, match="finite"):
        myopic_semi_axes(float("nan"))
    with pytest.raises(ValueError, match="positive"):
        myopic_semi_axes(-3.0, base_radius_m=0.0)
    with pytest.raises(ValueError, match="human range"):
        myopic_semi_axes(-3.0, base_radius_m=12.0)
    assert myopic_semi_axes(-15.0)[0] == pytest.approx(12 * MM + 15 * 0.175 * MM)
    assert myopic_semi_axes(6.0)[0] == pytest.approx(12 * MM - 6 * 0.175 * MM)


@pytest.mark.parametrize("point", [[0.0, 0.0, 0.0], [0.012, 0.0, 0.0], [-0.012, 0.0, 0.0]])
def test_limbus_arc_of_a_point_with_no_meridian_is_refused(point):
    # The centre (and the poles) of the globe have no meridian plane: the arc was NaN.
    from pineye.errors import InputError

    with pytest.raises(InputError, match="axial axis .* has no meridian"):
        variants.limbus_arc_distance((0.015625,) * 3, [point])
    with pytest.raises(InputError, match="axial axis .* has no meridian"):
        variants.limbus_arc_distance((0.012,) * 3, [0.001, 0.002, 0.003],
                                     centre=(0.001, 0.002, 0.003))
    ref = np.array([m.insertion for m in variants.reference_muscles()])
    assert np.all(np.isfinite(variants.limbus_arc_distance((0.012,) * 3, ref)))


@pytest.mark.parametrize("rule", RULES)
def test_a_globe_that_reaches_a_pulley_is_refused(rule, tmp_path):
    # the IR pulley is 14.1 mm from the globe centre
    with pytest.raises(PatientFileError, match="globe reaches the IR pulley"):
        generate_patient(semi_axes_mm=(14.5, 14.5, 14.5), insertions=rule)
    with pytest.raises(PatientFileError, match="globe reaches the IR pulley"):
        generate_patient(semi_axes_mm=(12.0, 14.5, 12.0), insertions=rule)
    spec = generate_patient(-9.0, insertions=rule)
    big = dataclasses.replace(spec, semi_axes_m=(0.0145, 0.0145, 0.0145))
    with pytest.raises(PatientFileError, match="insertions must lie within 1.5 mm"):
        write_patient_file(big, tmp_path / "big.urdf")
    assert not (tmp_path / "big.urdf").exists()


def test_a_globe_that_reaches_a_pulley_in_gaze_is_refused():
    """At -15 D the elongated globe, turned 30 deg up and 30 deg to the right, reaches the
    orbit-fixed IR pulley of the emmetropic orbit (a sphere would never sweep the orbit)."""
    with pytest.raises(PatientFileError, match=r"reaches the IR pulley .* at gaze \+30 deg"):
        generate_patient(-15.0)
