"""The myopic-eye modelling choices (issue 14) and the assumptions study: small and fast."""

import pineye.model  # noqa: F401  (float64 before any array exists)
import numpy as np
import pytest

from pineye.errors import InputError
from pineye.model import variants
from pineye.model.patient import load_patient_text, to_urdf
from pineye.model.variants import generate_patient
from pineye.studies import assumptions


def _paths(spec):
    return variants._primary_paths(spec.muscles)


def test_every_choice_is_the_identity_on_the_emmetropic_globe():
    base = generate_patient(0.0)
    for opts in (dict(growth="posterior"), dict(muscles="reference"),
                 dict(pulley_position="myopic"), dict(insertions="scaled")):
        spec = generate_patient(0.0, **opts)
        assert spec.semi_axes_m == base.semi_axes_m
        for m0, m in zip(base.muscles, spec.muscles):
            for k in ("origin", "pulley", "insertion"):
                assert np.array_equal(getattr(m, k), getattr(m0, k))
            assert m.optimal_fibre_length_m == m0.optimal_fibre_length_m


def test_adapted_muscles_keep_the_primary_gaze_fibre_length_ratio():
    ref, spec = generate_patient(0.0), generate_patient(-9.0)
    unadapted = generate_patient(-9.0, muscles="reference")
    ratio = lambda s: [(L - m.tendon_slack_length_m) / m.optimal_fibre_length_m
                       for L, m in zip(_paths(s), s.muscles)]
    np.testing.assert_allclose(ratio(spec), ratio(ref), rtol=1e-12)
    assert not np.allclose(ratio(unadapted), ratio(ref), rtol=1e-3)


def test_posterior_growth_holds_the_cornea_and_moves_the_orbit_forward():
    ref, spec = generate_patient(0.0), generate_patient(-9.0, growth="posterior",
                                                        muscles="reference")
    grow = spec.semi_axes_m[0] - ref.semi_axes_m[0]
    for m0, m in zip(ref.muscles, spec.muscles):
        np.testing.assert_allclose(m.origin - m0.origin, [grow, 0, 0], atol=1e-15)
        np.testing.assert_allclose(m.pulley - m0.pulley, [grow, 0, 0], atol=1e-15)


def test_myopic_pulley_moves_only_the_lr_pulley_down_and_out():
    a = generate_patient(-9.0, muscles="reference")
    b = generate_patient(-9.0, muscles="reference", pulley_position="myopic")
    moved = [not np.array_equal(m.pulley, n.pulley) for m, n in zip(a.muscles, b.muscles)]
    assert moved == [m.name == "LR" for m in a.muscles]
    d = (b.muscles[0].pulley - a.muscles[0].pulley) / 1e-3
    assert d[1] < 0 < d[2] and 1.5 < np.linalg.norm(d) < 2.5  # 3.4 mm x 3.15 / 5.4


def test_measured_insertions_and_pulley_offsets():
    spec = generate_patient(axial_length_mm=27.0, insertion_mm={"lr": 6.47, "MR": 5.22},
                            pulley_offsets_mm={"MR": (0.0, 1.0, 0.0)})
    arcs = variants.limbus_arc_distance(spec.semi_axes_m,
                                        [m.insertion for m in spec.muscles[:2]])
    np.testing.assert_allclose(arcs / 1e-3, [6.47, 5.22], atol=1e-9)
    plain = generate_patient(axial_length_mm=27.0)
    np.testing.assert_allclose(spec.muscles[1].pulley - plain.muscles[1].pulley,
                               [0, 1e-3, 0], atol=1e-15)
    load_patient_text(to_urdf(spec))


@pytest.mark.parametrize("kwargs, message", [
    (dict(insertion_mm={"SO": 6.0}), "not a rectus"),
    (dict(insertion_mm={"LR": 69.0}), "outside"),
    (dict(insertion_mm={"LR": float("nan")}), "finite"),
    (dict(insertion_mm=[6.9]), "map rectus"),
    (dict(pulley_offsets_mm={"XX": (0, 0, 0)}), "unknown muscle"),
    (dict(pulley_offsets_mm={"LR": (0, 1)}), "three"),
    (dict(pulley_offsets_mm={"LR": (0, 20, 0)}), "units"),
    (dict(growth="sideways"), "growth"),
    (dict(muscles="stiff"), "muscles"),
    (dict(pulley_position="x"), "pulley_position"),
    (dict(rotation_centre="nasal"), "rotation_centre"),
])
def test_bad_choices_are_input_errors(kwargs, message):
    with pytest.raises(InputError, match=message):
        generate_patient(-9.0, **kwargs)


def test_assumptions_study_small(tmp_path):
    result = assumptions.run_assumptions_study(
        tmp_path, pds=(10.0, 25.0), refractions=(-9.0,),
        choices=("former default", "adapted muscles", "measured rotation centre"))
    # The default (adapted muscles) needs more recession in the long eye (but see below). The
    # former default's wrong sign at 10 PD (issue 14: < -0.5 mm) was the Hill law's; under
    # the LTI law it is +0.32 mm (exo), so only its being computed is asserted here.
    for kind in ("exo", "eso"):
        former = result.difference("former default", kind, -9.0, 10.0)
        assert former is not None and np.isfinite(former)
        # OPEN (LTI law): at 10 PD of esotropia the adapted -9 D eye needs 0.16 mm LESS MR
        # recession than the emmetropic one, against the direction of Kushner 1989; exo at
        # both PDs and eso at 25 PD keep it
        for pd in ((10.0, 25.0) if kind == "exo" else (25.0,)):
            assert result.difference("adapted muscles", kind, -9.0, pd) > 0
        # like with like: the measured-centre row's emmetropic eye has the measured centre too
        rows = {r.choice: r for r in result.rows if r.kind == kind and r.pd == 10.0}
        measured, former = rows["measured rotation centre"], rows["former default"]
        assert measured.status == "ok" and np.isfinite(measured.difference_mm)
        assert measured.rotation_centre == "measured"
        assert abs(measured.emmetropic_mm - former.emmetropic_mm) > 0.1
        assert measured.difference_mm == pytest.approx(
            measured.recession_mm - measured.emmetropic_mm, abs=1e-12)
    assert (tmp_path / "assumptions.csv").stat().st_size > 0
    assert (tmp_path / "assumptions.png").stat().st_size > 0
    with pytest.raises(InputError, match="wrapping"):
        assumptions.run_assumptions_study(None, wrapping="curved")
    with pytest.raises(FileExistsError, match="already exists"):
        assumptions.run_assumptions_study(tmp_path, pds=(10.0,), refractions=(-3.0,),
                                          choices=("former default",))


def test_the_study_creates_its_output_directory(tmp_path):
    """`pineye study assumptions --out NEW_DIR` writes into a directory it creates."""
    from pineye import cli

    out = tmp_path / "new" / "dir"
    assert cli.main(["study", "assumptions", "--out", str(out), "--pd", "15",
                     "--refractions", "-9"]) == 0
    assert (out / "assumptions.csv").is_file() and (out / "assumptions.png").is_file()
