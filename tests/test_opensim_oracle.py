"""OpenSim as the oracle of pineye's mechanics (issue 12).

Exported emmetropic and -9 D patients, fixed pulleys, straight paths, dense Millard 2012
curves on the pineye side (OpenSim evaluates the curves exactly), activations a_healthy.
Targets: lengths and moment arms within 0.5 %, net torque within 1 %, equilibrium gaze within
0.1 PD, a replayed 25 PD plan within 0.3 PD before and after surgery.
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pytest

pytest.importorskip("opensim")

from pineye.errors import NoSolutionError, Status  # noqa: E402
from pineye.solving import TOLERANCES  # noqa: E402
from pineye.interop.conventions import coordinates_from_clinical  # noqa: E402
from pineye.interop.opensim import export_osim  # noqa: E402
from pineye.interop.oracle import GAZES_DEG, OpenSimEye, agreement, pineye_state  # noqa: E402
from pineye.interop.tabulate_curves import DENSE_FILE  # noqa: E402
from pineye.model.muscle import load_curves  # noqa: E402
from pineye.surgery.pathology import with_force_ratio  # noqa: E402
from pineye.model.patient import MUSCLES, SHIPPED_PATIENTS_DIR, load_patient  # noqa: E402
from pineye.surgery.planning import plan# noqa: E402
from pineye.surgery.stepwise import healthy_activations# noqa: E402
from pineye.surgery.recession import recessed  # noqa: E402

LENGTH_TOL = 5e-3
TORQUE_TOL = 1e-2
GAZE_TOL_PD = 0.1
REPLAY_TOL_PD = 0.3


@pytest.fixture(scope="module", params=["emmetropic.urdf", "myopic_-9D.urdf"])
def setup(request):
    curves = load_curves(resources.files("pineye.data").joinpath(DENSE_FILE))
    # OpenSim runs the Hill/Millard law: the oracle compares pineye's Hill plant
    pm = load_patient(SHIPPED_PATIENTS_DIR / request.param, pulleys="fixed", curves=curves,
                      force_law="hill")
    a = np.asarray(healthy_activations(pm).activations)
    # UPAT's tissue law per coordinate in OpenSim: these tests compare both laws against it
    eye = OpenSimEye(export_osim(pm, activations=a, tissue="fick"))
    return pm, a, eye, agreement(pm, eye, a)


@pytest.mark.parametrize("quantity", ["path_length", "fibre_length", "moment_arm"])
def test_lengths_and_moment_arms(setup, quantity):
    rows = setup[3]
    worst = max(r[quantity] for r in rows)
    assert worst < LENGTH_TOL, (quantity, worst)


@pytest.mark.parametrize("quantity", ["active_factor", "passive_factor", "tendon_force"])
def test_force_factors_and_tendon_forces(setup, quantity):
    worst = max(r[quantity] for r in setup[3])
    assert worst < LENGTH_TOL, (quantity, worst)


def test_net_torque_same_tissue_law(setup):
    # UPAT's per-coordinate tissue law on both sides: every gaze of the grid.
    rows = setup[3]
    assert len(rows) == len(GAZES_DEG)
    worst = max(r["torque_fick"] for r in rows)
    assert worst < TORQUE_TOL, worst


def test_net_torque_pineye_law_on_the_axes(setup):
    # pineye's own law (log R) is the same as UPAT's for rotations about one coordinate axis.
    for r in setup[3]:
        if sum(1 for x in r["gaze_deg"] if x) <= 1:
            assert r["torque_log"] < TORQUE_TOL, r


def test_tissue_laws_differ_at_obliques(setup):
    # The measured difference of decision 3 (log R vs Fick coordinates): ~0.14 N·mm.
    for r in setup[3]:
        if sum(1 for x in r["gaze_deg"] if x) == 2:
            assert 0.1 < r["torque_log_nmm"] < 0.2, r


def test_equilibrium_gaze(setup):
    pm, a, eye, _ = setup
    # a_healthy holds primary gaze; a stronger LR and SO pull the eye out and down.
    for da in (np.zeros(6), np.array([0.03, 0, 0, 0, 0.02, 0])):
        eq = eye.equilibrium(a + da)
        assert eq.status_of() == Status.CONVERGED and eq.residual_nm < TOLERANCES.oracle_torque_nm
        assert eq.coordinates is eq.value and eq.iterations <= TOLERANCES.max_iterations
        q = eq.value
        # pineye's equilibrium on the same law (Fick), Newton on its own generalized force
        qp = np.zeros(3)
        for _ in range(30):
            Q = pineye_state(pm.patient, qp, a + da, "fick").net_generalized_force
            J = np.column_stack([
                (pineye_state(pm.patient, qp + dq, a + da, "fick").net_generalized_force
                 - pineye_state(pm.patient, qp - dq, a + da, "fick").net_generalized_force) / 2e-6
                for dq in np.eye(3) * 1e-6])
            qp = qp - np.linalg.solve(J, Q)
        pd = lambda x: 100 * np.tan(x)  # noqa: E731
        assert np.max(np.abs(pd(q[:2]) - pd(qp[:2]))) < GAZE_TOL_PD, (q, qp)
        if not da.any():
            assert np.max(np.abs(pd(q))) < GAZE_TOL_PD


def test_oracle_equilibrium_reports_its_status(setup):
    # One Newton step from primary gaze does not reach 1e-12 N·m for a pulled eye: the
    # solve has no answer within its limit and says so in the error's status.
    _, a, eye, _ = setup
    pulled = a + np.array([0.03, 0, 0, 0, 0.02, 0])
    with pytest.raises(NoSolutionError, match="did not converge within the iteration limit"
                       r".* after 1 Newton steps") as err:
        eye.equilibrium(pulled, max_iterations=1)
    assert err.value.status == Status.MAX_ITERATIONS
    assert err.value.solver == "opensim_equilibrium"
    full = eye.equilibrium(pulled)
    assert full.iterations > 1 and full.status == Status.CONVERGED


def test_replayed_plan(setup):
    pm, _, _, _ = setup
    p = plan(25.0, "exo", patient=pm, pulleys="fixed", pathology="overacting")
    a = np.array([p.healthy_activations[m] for m in MUSCLES])
    mask = np.eye(6)[0]
    sick = with_force_ratio(pm.patient, mask, p.force_ratio)
    for r_mm, expected in ((0.0, p.deviation_pd), (p.recession_mm, p.residual.horizontal_pd),
                           (p.rounded_recession_mm, p.rounded_residual.horizontal_pd)):
        eye = OpenSimEye(export_osim(recessed(sick, mask, r_mm * 1e-3), activations=a,
                                     tissue="fick"))
        q = eye.equilibrium(a).value
        replayed = 100 * math.tan(-q[0])  # right eye: abduction = -r_eye_add_abd
        assert abs(replayed - expected) < REPLAY_TOL_PD, (r_mm, replayed, expected)


def test_oracle_detects_a_wrong_insertion(setup):
    # The comparison can fail: a 0.5 mm error in one insertion shows in the moment arms.
    pm, a, eye, _ = setup
    shifted = pm.patient.replace(insertion=pm.patient.insertion.at[0, 0].add(-0.5e-3))
    q = np.asarray(coordinates_from_clinical(np.radians((15, 0, 0))))
    o, p = eye.evaluate(q, a), pineye_state(shifted, q, a, "fick")
    assert np.max(np.abs(p.path_length - o.path_length) / o.path_length) > 1e-3
    assert np.linalg.norm(p.net_generalized_force - o.net_generalized_force) > \
        TORQUE_TOL * np.linalg.norm(o.net_generalized_force)


@pytest.mark.parametrize("file", ["emmetropic.urdf", "myopic_-9D.urdf"])
def test_wrapped_paths_against_opensim_wrap_objects(file):
    """Wrapped paths exported with the globe as OpenSim's WrapSphere (emmetropic, 12 mm) or
    WrapEllipsoid (-9 D, hybrid method) on every muscle: lengths and moment arms at primary
    gaze, +-25 deg and the corners of the +-35 deg field (benchmarks/opensim_wrap.py prints
    the table). On the sphere both engines solve the same great-circle wrap (to the 1e-9
    clearance of the exported sphere). On the ellipsoid pineye's path is the geodesic
    (tests/test_paths.py) and OpenSim's WrapEllipsoid is not: its path is ~2-3 um shorter
    than the shortest path outside the surface and its moment arms differ from the geodesic
    shooting's by up to 0.34 % (recti) and 0.66 % (IO), so the 0.1 % tolerance holds for
    the lengths; the moment arms' difference is OpenSim's own, measured against the
    independent solver and printed (pineye - OpenSim = geodesic - OpenSim to 1e-6)."""
    from pineye.interop.conventions import coordinate_axes, rotation_from_coordinates
    from pineye.interop.geodesic import numerical_path

    pm = load_patient(SHIPPED_PATIENTS_DIR / file, pulleys="fixed", force_law="hill",
                      paths="wrapped")
    p = pm.patient
    a = np.full(6, 0.2)
    text = export_osim(pm, activations=a)
    assert "PathWrap" in text
    eye = OpenSimEye(text)
    sphere = file == "emmetropic.urdf"
    gazes = ((0, 0, 0), (25, 0, 0), (-25, 0, 0), (0, 25, 0), (0, -25, 0), (35, 35, 0),
             (-35, -35, 0), (-35, 35, 0), (35, -35, 0))
    worst = np.zeros(3)  # length, arm (pineye vs OpenSim), arm (geodesic shooting vs OpenSim)
    for g in gazes:
        q = np.asarray(coordinates_from_clinical(np.radians(g), pm.side))
        o = eye.evaluate(q, a)
        s = pineye_state(p, q, a)
        dl = np.abs(s.path_length - o.path_length)
        scale = np.linalg.norm(o.moment_arm, axis=1)
        arm = np.linalg.norm(s.moment_arm - o.moment_arm, axis=1) / scale
        if sphere:
            assert np.all(dl < 1e-9) and np.all(arm < 1e-6), (g, dl, arm)
        R = np.asarray(rotation_from_coordinates(q))
        pulley_g = np.asarray(p.pulley) @ R  # fixed pulleys, in the globe frame
        geo = np.array([R @ numerical_path(pulley_g[i], p.insertion[i], p.globe_centre,
                                           p.semi_axes).moment_arm for i in range(6)])
        geo_arm = np.linalg.norm(geo @ np.asarray(coordinate_axes(q)) - o.moment_arm,
                                 axis=1) / scale
        assert np.all(np.abs(arm - geo_arm) < 1e-6), (g, arm, geo_arm)
        worst = np.maximum(worst, [np.max(dl / o.path_length), np.max(arm), np.max(geo_arm)])
    label = "sphere (emmetropic)" if sphere else "ellipsoid (-9 D, WrapEllipsoid hybrid)"
    print(f"\noracle | wrapped paths on the {label}, length vs OpenSim | {worst[0]:.2e} | 0.001")
    print(f"oracle | wrapped paths on the {label}, moment arm vs OpenSim | {worst[1]:.2e} | "
          f"0.001{'' if sphere else ' (not met: OpenSim is not the geodesic)'}")
    if not sphere:
        print(f"oracle | OpenSim WrapEllipsoid moment arm vs geodesic shooting (independent) | "
              f"{worst[2]:.2e} | (OpenSim's own error)")
    assert worst[0] < 1e-3
    assert worst[1] < (1e-6 if sphere else 1e-2)
    # a straight export of the same patient does not wrap: OpenSim then cuts the globe
    straight = OpenSimEye(export_osim(pm, activations=a, wrapping=False))
    assert np.all(straight.evaluate(np.zeros(3), a).path_length
                  < eye.evaluate(np.zeros(3), a).path_length)
