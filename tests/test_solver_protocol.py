"""The solver protocol's home and the own-position fixed point as one of its solves.

The protocol (:mod:`pineye.solving`) is a base-layer module: the solvers and the OpenSim
engines import the same types. The own-position iteration of a comitant eye
(:func:`pineye.solvers.versions.own_position_gaze`) is pinned here for exo and eso, right and
left eyes: CONVERGED with its last step under the tolerance, a true fixed point of the
proxsuite reference (the twin's QP at the eye's own position, the eye's equilibrium under the
composed command), the pre-operative eye at the measured deviation, and a non-finite command
reported (INNER_FAILED, its equilibrium DIVERGED) in the result and in the error the host
raises.
"""

from __future__ import annotations

import importlib

import jax
import numpy as np
import pytest

from pineye.errors import NoSolutionError, Status
from pineye.model.innervation import composed_command
from pineye.model.patient import DEFAULT_PATIENT_FILE, mirrored, parse_patient_xml, to_urdf
from pineye.solving import TOLERANCES, SolverResult, Tolerances
from pineye.solvers.versions import (GAZE_BATCH, eye_command, eye_gaze_angles,
                                     own_position_angles, own_position_batch)
from pineye.surgery.cases import eyes_in_version, unilateral_case
from pineye.units import rad_from_pd


def test_the_protocol_has_one_home():
    assert isinstance(TOLERANCES, Tolerances)
    assert TOLERANCES.own_position_rad > 0 and TOLERANCES.own_position_max_iterations > 0
    assert TOLERANCES.oracle_torque_nm > 0 and TOLERANCES.geodesic_m > 0
    with pytest.raises(ModuleNotFoundError, match="pineye.solvers.result"):
        importlib.import_module("pineye.solvers.result")
    with pytest.raises(AttributeError, match="cannot assign to field"):
        TOLERANCES.own_position_rad = 1.0


@pytest.fixture(scope="module")
def left_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("left") / "left.urdf"
    path.write_text(to_urdf(mirrored(parse_patient_xml(DEFAULT_PATIENT_FILE.read_text()))))
    return path


H_DEG = np.array([0.0, 25.0, -25.0])  # primary, right and left gaze (head-referenced)
V_DEG = np.zeros(3)


@pytest.mark.parametrize("kind", ["exo", "eso"])
@pytest.mark.parametrize("side", ["right", "left"])
def test_own_position_converges_to_the_fixed_point(kind, side, left_file):
    case = unilateral_case(25.0, kind, patient=None if side == "right" else left_file)
    e = eyes_in_version(case)[0]
    assert e.offset_deg and e.command_rule == "position"
    cache = case.cache()
    start, acts, _, _ = eye_command(e, H_DEG, V_DEG, cache)
    # three gazes, a non-finite command, padding: one compiled batch
    commands = np.concatenate([acts, np.full((1, 6), np.nan), np.repeat(acts[:1], 5, axis=0)])
    starts = np.concatenate([start, start[:1], np.repeat(start[:1], 5, axis=0)])
    assert commands.shape[0] == GAZE_BATCH
    r = jax.device_get(own_position_batch(e.healthy, e.eye, case.alpha, case.tone, commands,
                                          starts, np.zeros(GAZE_BATCH)))
    assert isinstance(r, SolverResult)
    status = [Status(int(x)) for x in r.status]
    assert status[:3] == [Status.CONVERGED] * 3, status
    assert np.all(r.step_rad[:3] <= TOLERANCES.own_position_rad)
    assert np.all((r.iterations[:3] >= 2)
                  & (r.iterations[:3] <= TOLERANCES.own_position_max_iterations))
    assert np.all(r.qp_ok[:3]) and np.all(r.equilibrium_status[:3] == int(Status.CONVERGED))
    # a non-finite command: the first equilibrium diverges (the iterate stays at its start),
    # the fixed point reports its inner solve's failure and which
    assert status[3] == Status.INNER_FAILED
    assert Status(int(r.equilibrium_status[3])) == Status.DIVERGED
    angles = r.fick_rad[:3]
    # A fixed point of the reference: the twin's proxsuite QP at the eye's own position and
    # the eye's equilibrium under the composed command give the same gaze back.
    own = cache.get(e.healthy, np.degrees(angles[:, 0]), V_DEG)
    again, _ = eye_gaze_angles(own.targets, composed_command(acts, own.activations), e.eye)
    assert np.max(np.abs(again - angles)) < 1e-8
    # Before surgery a comitant eye sits at gaze + offset: the measured deviation in primary
    # gaze, its sign the kind's (clinical signs: + = abducted)
    sign = 1.0 if kind == "exo" else -1.0
    assert angles[0, 0] == pytest.approx(sign * rad_from_pd(25.0), abs=1e-5)
    # the table's host path is the same solve, batched (the same program: to the last bit
    # but for XLA's reassociation) and gaze by gaze (its default for three gazes:
    # own_position_one, compiled apart: the same fixed point within its tolerance; 2e-12
    # rad apart when measured)
    for batched, atol in ((True, 1e-14), (False, TOLERANCES.own_position_rad)):
        host, residual = own_position_angles(e, acts, start, np.zeros(3), case.alpha,
                                             case.tone, batched=batched)
        np.testing.assert_allclose(host, angles, rtol=0, atol=atol)
        assert 0 <= residual < 1e-6


def test_the_host_raises_the_status_of_a_gaze_without_an_answer():
    case = unilateral_case(25.0, "exo")
    e = eyes_in_version(case)[0]
    start, acts, _, _ = eye_command(e, H_DEG, V_DEG, case.cache())
    acts[1] = np.nan  # the second of three gazes (right gaze: the right eye abducted)
    errors = []
    for batched in (False, True):  # gaze by gaze (the default for three) and batched
        with pytest.raises(NoSolutionError, match="no stable equilibrium under the "
                                                  "innervation of its own position") as err:
            own_position_angles(e, acts, start, np.zeros(3), case.alpha, case.tone,
                                batched=batched)
        errors.append((str(err.value), err.value.status, err.value.value))
    assert errors[0] == errors[1]
    assert errors[0][2][0] > 25.0  # the right gaze's (25 deg + the offset), not primary's
    assert err.value.status == Status.DIVERGED and err.value.solver == "equilibrium"
    assert len(err.value.value) == 2  # (abduction, elevation) deg of the gaze
