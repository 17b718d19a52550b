"""The import of the published UPAT v4 model, checked by OpenSim on the same file.

``import_osim`` keeps the file's insertions (UPAT's lie 0.01-1.02 mm outside its 12 mm
sphere); with ``project_insertions`` it moves them radially onto the sclera and says by how
much. OpenSim evaluates the published file (its FixationController removed) and pineye the
imported patient (Hill law, fixed pulleys, UPAT's tissue law per coordinate, the dense
Millard curves), on UPAT's straight paths (the file's PathWrapSets removed): the tolerances
of the oracle (lengths and moment arms 0.1 %, torques 0.5 %). UPAT's own wrapping (its
'axial' method on a 12 mm WrapEllipsoid that the insertions lie outside) is not what pineye
wraps on (the globe's ellipsoid scaled through the insertion): that difference is measured
and printed, not claimed.
"""

from __future__ import annotations

import re
from importlib import resources

import numpy as np
import pytest

pytest.importorskip("opensim")

from pineye.interop.opensim import (export_osim, import_osim, insertion_offsets,  # noqa: E402
                                    upat_v4_text)
from pineye.interop.oracle import OpenSimEye, agreement, format_agreement  # noqa: E402
from pineye.interop.tabulate_curves import DENSE_FILE  # noqa: E402
from pineye.model.globe import radial_distance_to_surface  # noqa: E402
from pineye.model.muscle import load_curves  # noqa: E402
from pineye.model.patient import MUSCLES, load_patient_text, parse_patient_xml  # noqa: E402
from pineye.surgery.recession import recessed  # noqa: E402

LENGTH_TOL = 1e-3  # lengths and moment arms, relative
TORQUE_TOL = 5e-3  # net generalized force, relative
UPAT = upat_v4_text()
UPAT_STRAIGHT = re.sub(r"<PathWrapSet>.*?</PathWrapSet>", "", UPAT, flags=re.S)
ACTIVATIONS = np.full(6, 0.2)


def _imported(text, project=False, paths="straight"):
    curves = load_curves(resources.files("pineye.data").joinpath(DENSE_FILE))
    return load_patient_text(import_osim(text, project_insertions=project), pulleys="fixed",
                             curves=curves, force_law="hill", paths=paths)


@pytest.fixture(scope="module")
def upat_straight():
    """OpenSim on UPAT's file, straight paths; the agreement rows of the kept and the projected
    import."""
    eye = OpenSimEye(UPAT_STRAIGHT)
    kept, projected = _imported(UPAT_STRAIGHT), _imported(UPAT_STRAIGHT, project=True)
    return eye, kept, agreement(kept, eye, ACTIVATIONS), agreement(projected, eye, ACTIVATIONS)


def test_import_keeps_the_file_insertions():
    pm = _imported(UPAT)
    spec = pm.spec
    assert spec.insertions == "kept"
    np.testing.assert_array_equal(np.asarray(pm.patient.insertion)[1], [0.0088, 0.0, -0.0096])
    assert np.all(pm.insertion_projection_m == 0)
    offsets = insertion_offsets(UPAT)
    assert offsets["MR"] == pytest.approx(1.023e-3, abs=1e-6)  # the file's MR: 13.02 mm out
    assert "kept" in spec.description and "MR +1.023 mm" in spec.description
    # a recession of 0 leaves a kept insertion where it is (it moves on the shell through it)
    mask = np.eye(6)[1]
    np.testing.assert_allclose(np.asarray(recessed(pm.patient, mask, 0.0).insertion),
                               np.asarray(pm.patient.insertion), atol=1e-15)


def test_projection_is_an_option_that_says_how_far():
    offsets = insertion_offsets(UPAT)
    kept, projected = _imported(UPAT), _imported(UPAT, project=True)
    assert projected.spec.insertions == "projected"
    semi = np.asarray(projected.spec.semi_axes_m)
    for i, m in enumerate(MUSCLES):
        moved = np.linalg.norm(np.asarray(projected.patient.insertion[i])
                               - np.asarray(kept.patient.insertion[i]))
        assert moved == pytest.approx(abs(offsets[m]), abs=1e-12), m
        assert abs(float(radial_distance_to_surface(semi, projected.patient.insertion[i]))) < 1e-12
        assert f"{m} {offsets[m] * 1e3:+.3f} mm" in projected.spec.description


def test_imported_eye_matches_opensim_on_the_same_file(upat_straight):
    _, _, rows, _ = upat_straight
    print("\n" + format_agreement("import of UPAT v4 (insertions kept), straight paths: pineye "
                                  "vs OpenSim on the published file", rows))
    worst = {c: max(r[c] for r in rows) for c in ("path_length", "moment_arm", "torque_fick")}
    print(f"oracle | import (kept), path length | {worst['path_length']:.2e} | {LENGTH_TOL:g}")
    print(f"oracle | import (kept), moment arm  | {worst['moment_arm']:.2e} | {LENGTH_TOL:g}")
    print(f"oracle | import (kept), net torque  | {worst['torque_fick']:.2e} | {TORQUE_TOL:g}")
    assert worst["path_length"] < LENGTH_TOL
    assert worst["moment_arm"] < LENGTH_TOL
    assert worst["torque_fick"] < TORQUE_TOL


def test_projected_import_is_measurably_another_eye(upat_straight):
    # the former import (insertions projected): the oracle sees the moved points
    _, _, _, rows = upat_straight
    arm = max(r["moment_arm"] for r in rows)
    print(f"\nimport with projected insertions: moment arms differ from OpenSim by up to "
          f"{arm:.1%} (the insertions moved by up to 1.02 mm)")
    assert arm > 10 * LENGTH_TOL


def test_round_trip_upat_import_export(upat_straight):
    eye, kept, _, _ = upat_straight
    # import -> export -> import: the same patient
    again = parse_patient_xml(import_osim(export_osim(kept)))
    for a, b in zip(kept.spec.muscles, again.muscles):
        for key in ("origin", "pulley", "insertion"):
            np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=0, atol=5e-13)
        assert (b.f_max_n, b.optimal_fibre_length_m, b.tendon_slack_length_m) == pytest.approx(
            (a.f_max_n, a.optimal_fibre_length_m, a.tendon_slack_length_m), rel=1e-9)
    assert again.insertions == "kept"
    # the exported model says to OpenSim what UPAT's file says (straight paths)
    exported = OpenSimEye(export_osim(kept, activations=ACTIVATIONS))
    for q in (np.zeros(3), np.radians([-20, 15, 5])):
        o, e = eye.evaluate(q, ACTIVATIONS), exported.evaluate(q, ACTIVATIONS)
        np.testing.assert_allclose(e.path_length, o.path_length, rtol=1e-9)
        np.testing.assert_allclose(e.moment_arm, o.moment_arm, rtol=0, atol=1e-11)
        np.testing.assert_allclose(e.tendon_force, o.tendon_force, rtol=1e-7)


def test_upat_wrapping_is_not_pineye_wrapping():
    """Measured, not claimed: UPAT wraps its paths on a 12 mm WrapEllipsoid by OpenSim's
    'axial' method, with insertions up to 1.02 mm outside it; pineye wraps on the globe's
    ellipsoid scaled through the insertion."""
    rows = agreement(_imported(UPAT, paths="wrapped"), OpenSimEye(UPAT), ACTIVATIONS)
    arm = max(r["moment_arm"] for r in rows)
    length = max(r["path_length"] for r in rows)
    print(f"\nUPAT's wrapped paths (not matched): path length up to {length:.2%}, moment arm "
          f"up to {arm:.1%} from pineye's wrapped import")
    assert length > LENGTH_TOL
