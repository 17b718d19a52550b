"""OpenSim checks the shipped default plant: LTI force law, active pulleys, straight paths.

The export writes each muscle as a PathSpring (stiffness K, resting length L_p - F_0(a)/K:
the LTI law, with a hard clamp for pineye's 0.002 N smooth one); the oracle
(:class:`pineye.interop.oracle.OpenSimEye`) places the pulleys per gaze by the rule the file
states, from OpenSim's kinematics of the insertions. Replayed in OpenSim: the six default
plans (exo and eso, 15 / 20 / 25 PD; the comitant pathology, the shipped tone) before
surgery, at r* and at the 0.5 mm dose, and the nine-gaze rows of 25 PD exotropia before and
after surgery. Tolerance 0.1 PD against pineye on the same law.

The orbital tissue is pineye's law on log R in both engines (an ExpressionBasedBushingForce
in OpenSim, :func:`pineye.interop.opensim.log_tissue_expressions`). UPAT's law per
coordinate is measured beside it (pineye solved with it, the same plant otherwise): the
column "UPAT tissue" is what that choice alone would move.

The same plant of the emmetropic eye on wrapped paths and of the -9 D eye on straight and
wrapped paths: lengths, moment arms, torques and equilibria (on the -9 D ellipsoid OpenSim's
WrapEllipsoid is not the geodesic pineye wraps on; that difference is measured and printed).

What OpenSim does not state, and is not in the comparison: pineye's smooth clamp of the LTI
tension (a PathSpring clamps hard; no muscle here is near slack, the rows agree to 1e-6 PD).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("opensim")

from pineye.interop.conventions import (clinical_from_coordinates,  # noqa: E402
                                        coordinate_axes, coordinates_from_clinical,
                                        fick_orbital_torque, rotation_from_coordinates)
from pineye.interop.opensim import export_osim, lti_resting_lengths  # noqa: E402
from pineye.interop.oracle import OpenSimEye, agreement, format_agreement  # noqa: E402
from pineye.model.patient import MUSCLES, load_patient  # noqa: E402
from pineye.model.plant import muscle_state, orbital_torque  # noqa: E402
from pineye.solvers.versions import eye_command, nine_gaze_positions  # noqa: E402
from pineye.surgery.cases import eyes_in_version  # noqa: E402
from pineye.surgery.planning import plan# noqa: E402
from pineye.surgery.stepwise import healthy_activations# noqa: E402
from pineye.surgery.procedures import plan_procedure  # noqa: E402
from pineye.surgery.recession import recessed  # noqa: E402

GAZE_TOL_PD = 0.1
LENGTH_TOL = 1e-3
TORQUE_TOL = 5e-3
PLANS = [("exo", 15.0), ("exo", 20.0), ("exo", 25.0), ("eso", 15.0), ("eso", 20.0),
         ("eso", 25.0)]


def _pd(angle_rad):
    return 100.0 * np.tan(angle_rad)


@jax.jit
def _fick_net_q(q, a, patient):
    """pineye's plant with UPAT's per-coordinate tissue law: generalized forces (N·m)."""
    R = rotation_from_coordinates(q)
    s = muscle_state(R, a, patient)
    tau = jnp.sum(s.tension[:, None] * s.moment_arm, axis=0) + fick_orbital_torque(
        R, patient.orbital_k_linear, patient.orbital_k_cubic)
    return coordinate_axes(q).T @ tau


_fick_jacobian = jax.jit(jax.jacfwd(_fick_net_q))


def _coordinate_newton(net_q, jacobian, patient, a, q0):
    """Newton on the coordinates q for net_q(q, a, patient) = 0 (N·m), from q0."""
    q, a = jnp.asarray(q0, dtype=float), jnp.asarray(a, dtype=float)
    for _ in range(30):
        Q = net_q(q, a, patient)
        if float(jnp.linalg.norm(Q)) < 1e-13:
            break
        q = q - jnp.linalg.solve(jacobian(q, a, patient), Q)
    return np.asarray(q)


def pineye_fick_equilibrium(patient, a, q0):
    return _coordinate_newton(_fick_net_q, _fick_jacobian, patient, a, q0)


def opensim_eye(patient, a):
    return OpenSimEye(export_osim(patient, activations=a), pulley_coupling=patient.pulley_coupling,
                      resting_lengths=partial(lti_resting_lengths, patient))


@pytest.fixture(scope="module")
def default_eye():
    pm = load_patient()  # the shipped defaults: LTI law, active pulleys, straight paths
    assert pm.patient.law.name == "lti" and pm.pulleys == "active"
    a = np.asarray(healthy_activations(pm).activations)
    return pm, a, opensim_eye(pm.patient, a)


def test_default_plant_quantities(default_eye):
    pm, a, eye = default_eye
    rows = agreement(pm, eye, a)
    print("\n" + format_agreement("default plant (LTI law as PathSprings, active pulleys placed "
                                  "per gaze, straight paths): pineye vs OpenSim", rows))
    worst = {c: max(r[c] for r in rows) for c in ("path_length", "tendon_force", "moment_arm",
                                                  "torque_fick", "torque_log")}
    print(f"oracle | default plant, path length | {worst['path_length']:.2e} | {LENGTH_TOL:g}")
    print(f"oracle | default plant, tension     | {worst['tendon_force']:.2e} | {TORQUE_TOL:g}")
    print(f"oracle | default plant, moment arm  | {worst['moment_arm']:.2e} | {LENGTH_TOL:g}")
    print(f"oracle | default plant, net torque  | {worst['torque_log']:.2e} | {TORQUE_TOL:g}")
    print(f"(UPAT's per-coordinate tissue law would differ by up to {worst['torque_fick']:.1%} "
          "in net torque at the oblique gazes)")
    assert worst["path_length"] < LENGTH_TOL and worst["moment_arm"] < LENGTH_TOL
    assert worst["tendon_force"] < TORQUE_TOL and worst["torque_log"] < TORQUE_TOL
    # the oracle can fail: with the pulleys left fixed, OpenSim sees another eye
    fixed = OpenSimEye(export_osim(pm.patient, activations=a),
                       resting_lengths=partial(lti_resting_lengths, pm.patient))
    off = agreement(pm, fixed, a, gazes_deg=((20, 0, 0),), tissues=("fick",))[0]
    assert off["path_length"] > 10 * LENGTH_TOL


def test_six_default_plans_replayed_in_opensim(default_eye):
    pm, _, base = default_eye
    lines = [f"{'plan':<12}{'dose mm':>9}{'pineye PD':>11}{'OpenSim PD':>12}"
             f"{'|difference|':>14}{'UPAT tissue PD':>16}"]
    worst = tissue = 0.0
    for kind, dev in PLANS:
        p = plan(dev, kind)
        assert p.pathology == "comitant" and p.force_law == "lti" and p.pulleys == "active"
        aligned = np.array([p.patient_activations[m] for m in MUSCLES])
        unoperated = np.array([p.preop_activations[m] for m in MUSCLES])
        mask = np.eye(6)[MUSCLES.index(p.muscle)]
        for r_mm, shipped in ((0.0, p.deviation_pd * (1 if kind == "exo" else -1)),
                              (p.recession_mm, p.residual.horizontal_pd),
                              (p.rounded_recession_mm, p.rounded_residual.horizontal_pd)):
            # before surgery the eye holds its unoperated command (the cyclovertical share of
            # its own position), after it the aligned eye's, as the plan does
            a = unoperated if r_mm == 0.0 else aligned
            eye_p = recessed(pm.patient, jnp.asarray(mask), r_mm * 1e-3)
            q0 = coordinates_from_clinical(np.radians((math.degrees(math.atan(shipped / 100)), 0, 0)))
            q_same = pineye_fick_equilibrium(eye_p, a, q0)
            eye = base if r_mm == 0.0 else opensim_eye(eye_p, a)
            q_os = eye.equilibrium(a, q0=q_same).value  # from the UPAT-law answer: a real solve
            h_same = _pd(np.asarray(clinical_from_coordinates(q_same))[0])
            h_os = _pd(np.asarray(clinical_from_coordinates(q_os))[0])
            d, t = abs(h_os - shipped), abs(h_same - shipped)
            worst, tissue = max(worst, d), max(tissue, t)
            lines.append(f"{kind} {dev:>4.0f} PD  {r_mm:>9.3f}{shipped:>11.3f}{h_os:>12.3f}"
                         f"{d:>14.2e}{h_same:>16.3f}")
    print("\nsix default plans replayed in OpenSim (horizontal deviation, + exo)\n"
          + "\n".join(lines))
    print(f"oracle | default plans replayed | {worst:.2e} PD | {GAZE_TOL_PD}")
    print(f"UPAT's per-coordinate tissue law instead would move the replays by up to "
          f"{tissue:.2e} PD")
    assert worst < GAZE_TOL_PD


def test_nine_gaze_of_25_pd_exotropia_in_opensim(default_eye):
    pm = default_eye[0]
    result = plan_procedure(25.0, "exo", "unilateral")
    cache = result.case.cache()
    positions = nine_gaze_positions()
    h = np.array([g.horizontal_deg for g in positions])
    v = np.array([g.vertical_deg for g in positions])
    lines = [f"{'table':<7}{'gaze (h, v) deg':<18}{'pineye H, V PD':>18}"
             f"{'OpenSim H, V PD':>20}{'|difference|':>14}{'UPAT tissue H, V':>20}"]
    worst = tissue = 0.0
    for label, ops in (("preop", ()), ("postop", result.operations_performed())):
        (e,) = eyes_in_version(result.case, ops)
        start, acts, targets, _ = eye_command(e, h, v, cache)
        from pineye.solvers.versions import eye_gaze_angles

        shipped, _ = eye_gaze_angles(start, acts, e.eye)  # clinical Fick angles (rad)
        eye = opensim_eye(e.eye, acts[0])
        for k in range(len(positions)):
            q0 = coordinates_from_clinical(shipped[k], pm.side)
            q_same = pineye_fick_equilibrium(e.eye, acts[k], q0)
            q_os = eye.equilibrium(acts[k], q0=q_same).value
            same = np.asarray(clinical_from_coordinates(q_same, pm.side))
            os_ = np.asarray(clinical_from_coordinates(q_os, pm.side))
            d = float(np.max(np.abs(_pd(os_[:2]) - _pd(shipped[k][:2]))))
            t = float(np.max(np.abs(_pd(same[:2]) - _pd(shipped[k][:2]))))
            worst, tissue = max(worst, d), max(tissue, t)
            lines.append(f"{label:<7}({h[k]:+.0f}, {v[k]:+.0f}){'':<8}"
                         f"{_pd(shipped[k][0]):>9.3f}{_pd(shipped[k][1]):>9.3f}"
                         f"{_pd(os_[0]):>10.3f}{_pd(os_[1]):>10.3f}{d:>14.2e}"
                         f"{_pd(same[0]):>10.3f}{_pd(same[1]):>10.3f}")
    print("\nnine-gaze rows of 25 PD exotropia in OpenSim (the patient eye's own angles, PD)\n"
          + "\n".join(lines))
    print(f"oracle | nine-gaze rows, 25 PD exo | {worst:.2e} PD | {GAZE_TOL_PD}")
    print(f"UPAT's per-coordinate tissue law instead would move the rows by up to {tissue:.3f} PD")
    assert worst < GAZE_TOL_PD


@jax.jit
def _log_net_q(q, a, patient):
    """pineye's plant with its own tissue law (log R): generalized forces (N·m)."""
    R = rotation_from_coordinates(q)
    s = muscle_state(R, a, patient)
    tau = jnp.sum(s.tension[:, None] * s.moment_arm, axis=0) + orbital_torque(R, patient)
    return coordinate_axes(q).T @ tau


_log_jacobian = jax.jit(jax.jacfwd(_log_net_q))


def _pineye_log_equilibrium(patient, a, q0):
    return _coordinate_newton(_log_net_q, _log_jacobian, patient, a, q0)


@pytest.mark.parametrize("name,paths", [("emmetropic", "wrapped"), ("myopic_-9D", "straight"),
                                        ("myopic_-9D", "wrapped")])
def test_default_plant_of_other_eyes_and_paths(name, paths):
    """The shipped plant (LTI law, active pulleys, log-R tissue) of the emmetropic eye on
    wrapped paths and of the -9 D eye on straight and wrapped paths, in OpenSim: lengths,
    moment arms and net torques over the oracle grid, and the equilibrium gaze of the healthy
    activations and of a stronger LR and SO. What OpenSim does not state: on the -9 D
    ellipsoid its WrapEllipsoid is not the geodesic pineye wraps on (tests/test_paths.py,
    test_opensim_oracle.py): the moment arms, torques and equilibria then carry OpenSim's
    own wrapping error, measured and printed, and bounded here by what it is (1 %, 2 %,
    0.5 PD) instead of the tolerances."""
    from pineye.model.patient import SHIPPED_PATIENTS_DIR

    pm = load_patient(SHIPPED_PATIENTS_DIR / f"{name}.urdf", paths=paths)
    assert pm.patient.law.name == "lti" and pm.pulleys == "active"
    a = np.asarray(healthy_activations(pm).activations)
    eye = opensim_eye(pm.patient, a)
    rows = agreement(pm, eye, a, tissues=("log",))
    worst = {c: max(r[c] for r in rows) for c in ("path_length", "moment_arm", "torque_log")}
    exact = not (paths == "wrapped" and name != "emmetropic")
    pd = lambda x: 100.0 * np.tan(x)  # noqa: E731
    gaze = 0.0
    for da in (np.zeros(6), np.array([0.03, 0, 0, 0, 0.02, 0])):
        q_p = _pineye_log_equilibrium(pm.patient, a + da, np.zeros(3))
        q_o = eye.equilibrium(a + da).value  # OpenSim's own Newton from primary gaze
        gaze = max(gaze, float(np.max(np.abs(pd(q_o[:2]) - pd(q_p[:2])))))
    label = f"{name}, {paths}"
    def note(value, tol):
        return " (not met: OpenSim's WrapEllipsoid is not the geodesic)" if value > tol else ""

    print(f"\noracle | default plant {label}, path length | {worst['path_length']:.2e} | "
          f"{LENGTH_TOL:g}")
    print(f"oracle | default plant {label}, moment arm | {worst['moment_arm']:.2e} | "
          f"{LENGTH_TOL:g}{note(worst['moment_arm'], LENGTH_TOL)}")
    print(f"oracle | default plant {label}, net torque | {worst['torque_log']:.2e} | "
          f"{TORQUE_TOL:g}{note(worst['torque_log'], TORQUE_TOL)}")
    print(f"oracle | default plant {label}, equilibria | {gaze:.2e} PD | {GAZE_TOL_PD}"
          f"{note(gaze, GAZE_TOL_PD)}")
    assert worst["path_length"] < LENGTH_TOL
    if exact:
        assert worst["moment_arm"] < LENGTH_TOL and worst["torque_log"] < TORQUE_TOL
        assert gaze < GAZE_TOL_PD
    else:
        assert worst["moment_arm"] < 1e-2 and worst["torque_log"] < 2e-2 and gaze < 0.5
    # plan replays (tolerance 0.3 PD): 25 PD exo and eso planned on this eye, the unoperated
    # eye under its command and the eye after the 0.5 mm dose under the aligned command,
    # each OpenSim's own equilibrium from pineye's answer
    replay = 0.0
    for kind in ("exo", "eso"):
        p = plan(25.0, kind, patient=pm)
        assert p.paths == paths
        mask = np.eye(6)[MUSCLES.index(p.muscle)]
        for r_mm, shipped, acts in (
                (0.0, 25.0 if kind == "exo" else -25.0, p.preop_activations),
                (p.rounded_recession_mm, p.rounded_residual.horizontal_pd,
                 p.patient_activations)):
            a_p = np.array([acts[m] for m in MUSCLES])
            eye_p = recessed(pm.patient, jnp.asarray(mask), r_mm * 1e-3)
            q_p = _pineye_log_equilibrium(eye_p, a_p, coordinates_from_clinical(
                np.radians((math.degrees(math.atan(shipped / 100)), 0, 0))))
            q_o = opensim_eye(eye_p, a_p).equilibrium(a_p, q0=q_p).value
            h_o = _pd(np.asarray(clinical_from_coordinates(q_o))[0])
            replay = max(replay, abs(h_o - shipped))
    print(f"oracle | default plant {label}, plans replayed (25 PD exo, eso) | {replay:.2e} PD"
          f" | 0.3{note(replay, 0.3)}")
    assert replay < (0.3 if exact else 0.5)
