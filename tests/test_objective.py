"""The activation objective (pineye.model.objective): the uniform tone ("activation") and the
motoneuron-recruitment target ("recruitment"), one (H, g) for proxsuite and the batched path.

Nothing here pins a number of the shipped calibration: tones are either the model's own
(default_tone) or stated, and relations are compared between objectives.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from pineye.errors import InputError
from pineye.model.objective import (RECRUITMENT_RANGE_RAD, make_objective, recruitment_drive,
                                    tone_target)
from pineye.model.plant import muscle_state
from pineye.solvers.activation import (activations_holding_gaze, gaze_qp, jit_gaze_qp,
                                       kkt_residual, qp_matrices, solve_activation_qp)
from pineye.solvers.versions import listing_rotation
from pineye.surgery import batch
from pineye.surgery.arguments import resolve_patient
from pineye.surgery.calibrations import default_tone

LR, MR = 0, 1


@pytest.fixture(scope="module")
def recruit():
    return resolve_patient(None, objective="recruitment")


@pytest.fixture(scope="module")
def uniform():
    return resolve_patient(None, objective="activation")


def _R(abduction_deg, elevation_deg=0.0):
    return jnp.asarray(listing_rotation(math.radians(abduction_deg),
                                        math.radians(elevation_deg), 1.0))


def _acts(pm, abductions, tone):
    return np.array([activations_holding_gaze(_R(th), pm.patient, tone=tone).activations
                     for th in abductions])


# ----------------------------------------------------------------------------- the target


def test_recruitment_drive_is_the_population_of_uniform_thresholds():
    # Units k (theta - theta_j)_+ with thresholds uniform on [-1, 1]: the population is the
    # mean, k (1 + x)^2 / 4 inside the range and k x beyond it; normalised to 1 at x = 0.
    thresholds = np.linspace(-1.0, 1.0, 200001)
    for x in (-1.5, -0.7, -0.2, 0.0, 0.4, 1.0, 1.6):
        population = np.mean(np.maximum(x - thresholds, 0.0))
        assert float(recruitment_drive(x)) == pytest.approx(population / 0.25, rel=1e-4,
                                                            abs=1e-6)


@settings(deadline=None, max_examples=40)
@given(st.floats(-2.0, 2.0))
@example(1.0)
@example(-1.0)  # the range's ends: the autodiff derivative must be the two-sided one there
def test_recruitment_drive_is_c1_and_monotone(x):
    d = jax.grad(recruitment_drive)(x)
    h = 1e-6
    fd = (float(recruitment_drive(x + h)) - float(recruitment_drive(x - h))) / (2 * h)
    assert float(d) >= 0.0
    assert float(d) == pytest.approx(fd, abs=1e-4)


def test_both_objectives_agree_in_primary_gaze(recruit, uniform):
    # rho(0) = 1: the recruitment target is the tone itself in primary gaze, so the primary-
    # gaze plan (and the tone calibrated on it) is the same for both objectives.
    t = default_tone()
    arm0 = muscle_state(jnp.eye(3), jnp.ones(6), recruit.patient).moment_arm
    assert np.allclose(tone_target(jnp.eye(3), t, recruit.patient.objective, arm0), t)
    a_r = activations_holding_gaze(jnp.eye(3), recruit.patient, tone=t).activations
    a_u = activations_holding_gaze(jnp.eye(3), uniform.patient, tone=t).activations
    assert np.allclose(a_r, a_u, atol=1e-9)


def test_recruitment_target_follows_each_muscles_field(recruit):
    # theta_i = u_i . q: abduction is the LR's field and out of the MR's, by the same angle.
    t = 0.2
    arm0 = muscle_state(jnp.eye(3), jnp.ones(6), recruit.patient).moment_arm
    x = math.radians(25.0) / RECRUITMENT_RANGE_RAD
    target = np.asarray(tone_target(_R(25.0), t, recruit.patient.objective, arm0))
    assert target[LR] == pytest.approx(t * (1 + x) ** 2, rel=0.02)
    assert target[MR] == pytest.approx(t * (1 - x) ** 2, rel=0.05)


def test_unknown_objective_is_an_input_error():
    with pytest.raises(InputError, match="objective"):
        make_objective("effort")
    with pytest.raises(InputError, match="objective"):
        resolve_patient(None, objective="tension")


# ----------------------------------------------------------------------------- graded antagonists


@pytest.mark.parametrize("tone", [0.10, None])  # Collins-compatible tone; the shipped one
def test_recruitment_keeps_the_fellow_eyes_antagonist_graded_over_25_deg(recruit, uniform,
                                                                          tone):
    # Motoneurons of both horizontal recti fire linearly in eye position above thresholds
    # spread over the whole range (Robinson 1970, Fuchs & Luschei 1970): the antagonist is
    # still innervated 25 deg out of its field, and its innervation falls as the eye moves
    # out of its field. The MR's activation over 0..25 deg abduction (the LR's over 0..25
    # deg adduction) stays > 0, and above what the uniform tone leaves it.
    tone = default_tone() if tone is None else tone
    abd = np.arange(0.0, 26.0, 5.0)
    a_r_abd, a_u_abd = _acts(recruit, abd, tone), _acts(uniform, abd, tone)
    a_r_add, a_u_add = _acts(recruit, -abd, tone), _acts(uniform, -abd, tone)
    for a_r, a_u, ant in ((a_r_abd, a_u_abd, MR), (a_r_add, a_u_add, LR)):
        assert np.all(a_r[:, ant] > 0.2 * tone)
        assert np.all(a_r[1:, ant] > a_u[1:, ant])
        # out of its field the antagonist never exceeds its primary-gaze innervation
        assert np.all(a_r[1:, ant] < a_r[0, ant])


def test_recruitment_antagonist_monotone_at_a_tone_of_collins_tensions(recruit):
    # At tone 0.10 (primary-gaze recti ~14 g, Collins' out-of-field 8-12 g within reach) the
    # recruitment command is monotone in eye position for both antagonists over +-25 deg, as
    # each motoneuron's rate is. (At the dose-calibrated tone ~0.2 the MR's activation rises
    # again by < 0.01 beyond 15 deg out of field: the target's reciprocal slope 4t/Theta
    # exceeds what the plant's torque balance allows, and the QP projects the excess onto
    # co-contraction; reported in the README.)
    abd = np.arange(0.0, 26.0, 5.0)
    mr = _acts(recruit, abd, 0.10)[:, MR]
    lr = _acts(recruit, -abd, 0.10)[:, LR]
    assert np.all(np.diff(mr) < 0) and np.all(mr > 0)
    assert np.all(np.diff(lr) < 0) and np.all(lr > 0)


def test_recruitment_raises_the_agonists_in_field_tension(recruit, uniform):
    # Collins 1981: ~59 g (LR) and ~75 g (MR) at 50 deg in field. The recruitment command
    # grows in the agonist's field; the uniform tone's grows only by the torque balance.
    from pineye.studies.plantchecks import collins_checks

    t = default_tone()
    c_r = collins_checks(recruit.patient, tone=t)
    c_u = collins_checks(uniform.patient, tone=t)
    assert c_r["LR_in_50_g"] > c_u["LR_in_50_g"] + 5.0
    assert c_r["MR_in_50_g"] > c_u["MR_in_50_g"] + 5.0
    assert 40.0 <= c_r["LR_in_50_g"] <= 75.0 and 40.0 <= c_r["MR_in_50_g"] <= 75.0


# ----------------------------------------------------------------------------- the QP


@pytest.mark.parametrize("gaze", [(0.0, 0.0), (25.0, 0.0), (-25.0, 10.0), (40.0, -20.0)])
def test_recruitment_qp_is_optimal_kkt(recruit, gaze):
    # Box-QP optimality: for each i, grad_i = 0 inside (0, 1), >= 0 at 0, <= 0 at 1; and no
    # feasible point has a lower objective (random points of the box and small moves).
    t = default_tone()
    A, b, target = jit_gaze_qp(_R(*gaze), recruit.patient, t)
    A, b, target = np.asarray(A), np.asarray(b), np.asarray(target)
    res = solve_activation_qp(A, b, tone=t, target=target)
    H, g = qp_matrices(A, b, 1e-3, target)
    x = res.activations
    grad = H @ x + g
    scale = max(1.0, float(np.max(np.abs(g))))
    inside = (x > 1e-9) & (x < 1 - 1e-9)
    assert np.all(np.abs(grad[inside]) < 1e-6 * scale)
    assert np.all(grad[x <= 1e-9] > -1e-6 * scale)
    assert np.all(grad[x >= 1 - 1e-9] < 1e-6 * scale)
    assert kkt_residual(H, g, x) < 1e-6 * scale

    def f(a):
        return 0.5 * a @ H @ a + g @ a

    rng = np.random.default_rng(1)
    for y in np.concatenate([rng.uniform(0, 1, (200, 6)),
                             np.clip(x + 1e-3 * rng.standard_normal((200, 6)), 0, 1)]):
        assert f(y) >= f(x) - 1e-9 * scale
    # the objective the QP minimises is the documented one, up to a constant
    s = 1e3

    def J(a):
        return (np.sum((s * (A @ a + b)) ** 2) + 1e-3 * np.sum((a - target) ** 2))

    y = rng.uniform(0, 1, 6)
    assert J(y) - J(x) == pytest.approx(f(y) - f(x), rel=1e-9, abs=1e-9)


def test_one_function_forms_the_qp_for_proxsuite_and_jax(recruit):
    # qp_matrices is traced by the batched path and run in numpy for proxsuite: same (H, g).
    t = default_tone()
    Rs = jnp.stack([_R(25.0), _R(-30.0, 15.0)])
    A, b, target = jax.vmap(gaze_qp, in_axes=(0, None, None))(Rs, recruit.patient, t)
    H_jax, g_jax = jax.jit(jax.vmap(lambda A_, b_, t_: qp_matrices(A_, b_, 1e-3, t_)))(
        A, b, target)
    for k in range(2):
        H_np, g_np = qp_matrices(np.asarray(A[k]), np.asarray(b[k]), 1e-3,
                                 np.asarray(target[k]))
        assert np.allclose(np.asarray(H_jax[k]), H_np, rtol=1e-12, atol=1e-9)
        assert np.allclose(np.asarray(g_jax[k]), g_np, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("objective", ["activation", "recruitment"])
def test_batched_activations_equal_proxsuite(objective):
    # The batched path (Cholesky interior solution, proxsuite fallback) and one proxsuite
    # solve per patient give the same activations for either objective, on perturbed eyes
    # and with the comitant-style eccentric command not involved (primary gaze).
    pm = resolve_patient(None, objective=objective)
    p = pm.patient
    eyes = [p, p.replace(f_max=p.f_max * jnp.array([1.2, 0.9, 1, 1, 1, 1])),
            p.replace(passive_scale=p.passive_scale * 1.3)]
    stacked = batch.stack_patients(eyes)
    t = default_tone()
    acts, ok, _, _ = batch.batch_activations(stacked, tone=t)
    assert np.all(ok)
    for k, e in enumerate(eyes):
        ref = activations_holding_gaze(jnp.eye(3), e, tone=t).activations
        assert np.allclose(acts[k], ref, atol=1e-8)


def test_plan_names_the_objective(recruit):
    from pineye.surgery.planning import plan

    p = plan(20, "exo", objective="recruitment")
    assert p.objective == "recruitment"
    assert plan(20, "exo").objective == "activation"
    assert "objective" in p.to_dict()


# ----------------------------------------------------------------------------- LR paresis


def _h(table, name):
    return next(r.horizontal_pd for r in table if r.position == name)


def test_lr_paresis_grows_in_abduction_with_the_recruitment_command():
    # The physics of a sixth-nerve palsy: the weak LR is most in demand in its own field, so
    # with the fellow eye fixing (primary deviation) the esotropia grows in abduction. The
    # torque it lacks is (1 - k) x its active force, which grows with the LR's command; the
    # deviation grows by that deficit over the eye's stiffness. The recruitment command
    # rises in the LR's field as motoneurons are recruited (Robinson 1970), the uniform tone's
    # only by the torque balance: the recruitment reading gives the > 10 PD growth of a
    # palsy, the uniform tone about 7 PD (same tone, same F_max pathology, nothing fitted).
    from pineye.clinical.ninegaze import nine_gaze

    t = default_tone()
    grow, lr_rise = {}, {}
    for obj in ("recruitment", "activation"):
        ng = nine_gaze(20, "eso", pathology="paretic", procedure="none", tone=t, objective=obj)
        assert ng.objective == obj
        grow[obj] = _h(ng.preop, "primary") - _h(ng.preop, "right")
        pm = resolve_patient(None, objective=obj)
        a = _acts(pm, [0.0, 25.0], t)
        lr_rise[obj] = a[1, LR] - a[0, LR]
    assert grow["recruitment"] > 10.0
    assert grow["recruitment"] > grow["activation"] + 2.0
    assert lr_rise["recruitment"] > lr_rise["activation"]
    # growth per unit of the LR command's rise: the same mechanism under both (within 30 %)
    ratio = (grow["recruitment"] / lr_rise["recruitment"]) / (grow["activation"]
                                                              / lr_rise["activation"])
    assert 0.7 < ratio < 1.3


def test_lr_paresis_fmax_or_innervation_scaling_agree_under_the_lti_law(uniform):
    # Under the LTI law scaling the LR's F_max also scales its passive reference tension
    # F_max s_P f_P(l_p), which a nerve palsy (innervation scaled) leaves intact; that term
    # is small against the active one in primary gaze, so the two readings of a paresis
    # sized for 20 PD agree within 1 PD at 25 deg abduction: the choice does not limit the
    # growth in abduction (the LR's command does, test above).
    from scipy.optimize import brentq

    from pineye.solvers.equilibrium import equilibrium_deviation
    from pineye.surgery.pathology import with_force_ratio

    p, t = uniform.patient, default_tone()
    eqd = jax.jit(equilibrium_deviation)
    mask = jnp.eye(6)[LR]
    a0, a25 = _acts(uniform, [0.0, 25.0], t)

    def h(a, eye, th):
        eq, ang = eqd(jnp.asarray(a), eye, _R(th))
        assert bool(eq.converged) and bool(eq.stable)
        return float(ang[0])

    target = -math.atan(0.2)
    scale = lambda k: np.r_[k, np.ones(5)]
    k_f = brentq(lambda k: h(a0, with_force_ratio(p, mask, k), 0.0) - target, 0.2, 1.0,
                 xtol=1e-10)
    k_i = brentq(lambda k: h(a0 * scale(k), p, 0.0) - target, 0.2, 1.0, xtol=1e-10)
    assert k_i < k_f < 1.0  # the innervational reading needs a weaker LR (no passive share)
    d_f = h(a25, with_force_ratio(p, mask, k_f), 25.0) - math.radians(25.0)
    d_i = h(a25 * scale(k_i), p, 25.0) - math.radians(25.0)
    assert abs(math.tan(d_f) - math.tan(d_i)) < 0.01  # < 1 PD
    assert d_f < target and d_i < target  # both grow in abduction
