"""The plant's path choice (pineye.model.paths): straight or wrapped, a static pytree field.

Pins: the ellipsoid path (a geodesic) equals the closed form on a sphere and geodesic
shooting on the -9 D ellipsoid; the activation map stays exact; the moment arm is minus the
length gradient (fixed pulleys, sphere and ellipsoid, through wrap/unwrap, also about an
offset globe centre) and finite differences agree; a recession
within the arc of contact leaves the moment arm unchanged; both force laws agree in primary
gaze on wrapped paths as on straight ones; a compiled function is traced once per choice; a patient loaded on straight paths gets
its wrapped-path reference when switched to them, the one a patient loaded on wrapped paths
has."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_rotations
from pineye.errors import InputError, Status
from pineye.model.forcelaw import reference_fibre_length, with_force_law
from pineye.model.insertions import recessed
from pineye.model.patient import MUSCLES, load_patient
from pineye.model.paths import check_paths, paths_name, with_paths
from pineye.model.plant import activation_torque_map, muscle_state, net_torque
from pineye.model.rotations import exp_so3, rotation_from_fick
from pineye.model.wrapping import ellipsoid_path, sphere_path

_state = jax.jit(muscle_state)
_map = jax.jit(activation_torque_map)
_net = jax.jit(net_torque)
A = jnp.full(6, 0.2)


@pytest.fixture(scope="module")
def wrapped():
    return with_paths(load_patient().patient, "wrapped")


def _length(patient, R):
    return muscle_state(R, A, patient).path_length


_length_at = jax.jit(lambda p, R, d: _length(p, exp_so3(d) @ R))
_length_grad = jax.jit(jax.jacfwd(lambda d, p, R: _length(p, exp_so3(d) @ R)))


@pytest.mark.parametrize("angle_deg", [5.0, 40.0, 80.0, 100.0, 150.0])
def test_ellipsoid_path_is_the_sphere_closed_form_on_a_sphere(angle_deg):
    r = 12e-3
    pulley = jnp.array([-10.2e-3, 0.3e-3, 12.0e-3])
    n = jnp.cross(jnp.array([1.0, 0, 0]), pulley)
    ins = exp_so3(jnp.radians(angle_deg) * n / jnp.linalg.norm(n)) @ jnp.array([r, 0, 0])
    s = sphere_path(pulley, ins)
    e = ellipsoid_path(pulley, ins, jnp.zeros(3), jnp.full(3, 11e-3))  # scaled through I
    assert bool(s.wrapped) == bool(e.wrapped)
    for a, b in zip(s[:4], e[:4]):
        assert np.allclose(np.asarray(a), np.asarray(b), atol=1e-15)


@pytest.mark.parametrize("name", ["emmetropic", "myopic_-9D"])
def test_wrapped_reference_computed_when_switched(name):
    """Loaded on straight paths, the LTI law's wrapped-path reference is left out (its
    plans never read it); switching to wrapped paths computes it, equal to the one of the
    same file loaded on wrapped paths; replacing the static field alone is refused by
    name."""
    straight = load_patient(f"pineye/data/patients/{name}.urdf").patient
    assert straight.law.wrapped_reference_fibre_length is None
    loaded = load_patient(f"pineye/data/patients/{name}.urdf", paths="wrapped").patient
    switched = with_paths(straight, "wrapped")
    np.testing.assert_array_equal(np.asarray(switched.law.wrapped_reference_fibre_length),
                                  np.asarray(loaded.law.wrapped_reference_fibre_length))
    np.testing.assert_array_equal(np.asarray(reference_fibre_length(switched)),
                                  np.asarray(loaded.law.wrapped_reference_fibre_length))
    assert not np.allclose(np.asarray(loaded.law.wrapped_reference_fibre_length),
                           np.asarray(loaded.law.reference_fibre_length))
    back = with_paths(switched, "straight")
    np.testing.assert_array_equal(np.asarray(reference_fibre_length(back)),
                                  np.asarray(straight.law.reference_fibre_length))
    with pytest.raises(InputError, match="with_paths"):
        reference_fibre_length(straight.replace(paths="wrapped"))


def test_choice_is_static_named_and_checked(wrapped):
    assert paths_name(wrapped) == "wrapped"
    assert paths_name(with_paths(wrapped, "straight")) == "straight"
    with pytest.raises(InputError, match="paths"):
        check_paths("curved")
    straight = with_paths(wrapped, "straight")
    # a static field: the same leaves, a different structure (one trace per choice, and the
    # straight plant's graph carries no wrapping geometry)
    assert (jax.tree_util.tree_structure(straight) != jax.tree_util.tree_structure(wrapped))
    assert len(jax.tree_util.tree_leaves(straight)) == len(jax.tree_util.tree_leaves(wrapped))
    # the LR, MR, SR, IR and both obliques cut the 12 mm globe in primary gaze: all wrap
    arcs = np.asarray(_state(jnp.eye(3), A, wrapped).arc_of_contact)
    assert np.all(arcs > 1e-3)
    assert np.all(np.asarray(_state(jnp.eye(3), A, straight).arc_of_contact) == 0)
    # the wrapped path is longer than the chord through the globe
    assert np.all(np.asarray(_state(jnp.eye(3), A, wrapped).path_length)
                  > np.asarray(_state(jnp.eye(3), A, straight).path_length))


@pytest.mark.parametrize("k", range(4))
def test_activation_map_is_exact_on_wrapped_paths(wrapped, k):
    R = random_rotations(4, max_angle_rad=0.6, seed=11)[k]
    a = jnp.asarray(np.random.default_rng(k).uniform(0.05, 1, 6))
    for law in ("lti", "hill"):
        p = with_force_law(wrapped, law)
        Am, b = _map(R, p)
        assert np.allclose(np.asarray(Am @ a + b), np.asarray(_net(R, a, p)), rtol=1e-10,
                           atol=1e-15)


def _horizontal(h_deg):
    return rotation_from_fick(jnp.radians(h_deg), 0.0)


def _edge_deg(patient, muscle, lo, hi):
    """The horizontal gaze (deg) where ``muscle`` wraps/unwraps, by bisection."""
    arc = lambda h: float(_state(_horizontal(h), A, patient).arc_of_contact[muscle])  # noqa: E731
    assert (arc(lo) > 0) != (arc(hi) > 0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if (arc(mid) > 0) == (arc(lo) > 0) else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("name,centre_mm", [("emmetropic", (0.0, 0.0, 0.0)),
                                            ("emmetropic", (0.6, -0.3, 0.4)),
                                            ("myopic_-9D", (0.0, 0.0, 0.0))])
def test_moment_arm_is_minus_the_length_gradient_through_wrap_unwrap(name, centre_mm):
    """Fixed pulleys, the 12 mm sphere (about its own centre, offset from the joint or not)
    and the -9 D ellipsoid (geodesic wrapping): the tension at the tangent point does the
    virtual work of the path length on both sides of the edge where the MR leaves the globe
    (exactly on the sphere; to the geodesic's discretisation, < 1e-11 m, on the ellipsoid),
    the path is continuous there and its derivatives are finite."""
    p = with_paths(load_patient(f"pineye/data/patients/{name}.urdf").patient, "wrapped")
    p = p.with_fixed_pulleys().replace(globe_centre=jnp.asarray(centre_mm) * 1e-3)
    atol = 1e-12 if name == "emmetropic" else 1e-11
    mr = MUSCLES.index("MR")
    # the MR lies on the globe in primary gaze and clears it in far adduction
    adducted = 40.0 if float(_state(_horizontal(40.0), A, p).arc_of_contact[mr]) == 0 else -40.0
    edge = _edge_deg(p, mr, 0.0, adducted)
    h = 1e-6
    for g in (edge - 0.05, edge + 0.05, 0.0, 25.0, -25.0):
        R = _horizontal(g)
        s = _state(R, A, p)
        jac = np.asarray(_length_grad(jnp.zeros(3), p, R))  # (6, 3) dL/d(rotation vector)
        assert np.all(np.isfinite(jac))
        assert np.allclose(-jac, np.asarray(s.moment_arm), atol=atol)
        fd = np.stack([(np.asarray(_length_at(p, R, h * e)) - np.asarray(_length_at(p, R, -h * e)))
                       / (2 * h) for e in np.eye(3)], axis=1)
        assert np.allclose(-fd, np.asarray(s.moment_arm), atol=1e-9)
    # continuous through the edge: length and moment arm
    below, above = (_state(_horizontal(edge + d), A, p) for d in (-1e-7, 1e-7))
    assert abs(float(below.path_length[mr] - above.path_length[mr])) < 1e-10
    assert np.allclose(below.moment_arm[mr], above.moment_arm[mr], atol=1e-10)
    # and wrapped on one side only
    assert (float(below.arc_of_contact[mr]) > 0) != (float(above.arc_of_contact[mr]) > 0)


def test_on_the_myopic_ellipsoid_the_arm_is_minus_the_length_gradient():
    """The wrapped path on the ellipsoid is a geodesic: the tension at its tangent point does
    the virtual work of its length, for the recti and the obliques (a plane section would
    not: ~0.1 % recti, ~2 % IO)."""
    p = with_paths(load_patient("pineye/data/patients/myopic_-9D.urdf").patient,
                   "wrapped").with_fixed_pulleys()
    for g in (0.0, 25.0):
        R = _horizontal(g)
        arm = np.asarray(_state(R, A, p).moment_arm)
        jac = -np.asarray(_length_grad(jnp.zeros(3), p, R))
        rel = np.linalg.norm(arm - jac, axis=1) / np.linalg.norm(arm, axis=1)
        assert np.all(rel < 1e-8), rel  # measured < 1e-10


@pytest.mark.parametrize("name,muscle", [("emmetropic", "LR"), ("emmetropic", "MR"),
                                         ("myopic_-9D", "LR")])
def test_recession_within_the_arc_of_contact_leaves_the_plant_moment_arm_unchanged(name, muscle):
    p = with_paths(load_patient(f"pineye/data/patients/{name}.urdf").patient, "wrapped")
    i = MUSCLES.index(muscle)
    mask = jnp.eye(6)[i]
    before = _state(jnp.eye(3), A, p)
    arc = float(before.arc_of_contact[i])
    assert arc > 3e-3
    # on the sphere exactly; on the -9 D ellipsoid the recession runs along the plane
    # section (pineye.model.globe), not along the geodesic the muscle lies on, so the
    # tangent point moves a little: measured 2.2e-4 of the arm, 0.5 nm of length
    sphere = name == "emmetropic"
    for r in (1e-3, 0.5 * arc, 0.9 * arc):
        after = _state(jnp.eye(3), A, recessed(p, mask, r))
        change = np.linalg.norm(after.moment_arm[i] - before.moment_arm[i])
        assert change < (1e-13 if sphere else 5e-4 * np.linalg.norm(before.moment_arm[i]))
        assert float(after.path_length[i]) == pytest.approx(float(before.path_length[i]) - r,
                                                            abs=1e-12 if sphere else 2e-9)
    # past the tangent point the muscle leaves at the insertion: the arm shrinks
    past = _state(jnp.eye(3), A, recessed(p, mask, arc + 2e-3))
    assert float(past.arc_of_contact[i]) == 0.0
    assert np.linalg.norm(past.moment_arm[i]) < np.linalg.norm(before.moment_arm[i]) - 1e-5
    # on straight paths every recession changes the arm (the chord rotates)
    s = with_paths(p, "straight")
    assert not np.allclose(_state(jnp.eye(3), A, recessed(s, mask, 2e-3)).moment_arm[i],
                           _state(jnp.eye(3), A, s).moment_arm[i], atol=1e-6)


def test_both_force_laws_agree_in_primary_gaze_on_wrapped_paths(wrapped):
    a = jnp.asarray(np.random.default_rng(3).uniform(0.05, 0.5, 6))
    lti = _state(jnp.eye(3), a, with_force_law(wrapped, "lti")).tension
    hill = _state(jnp.eye(3), a, with_force_law(wrapped, "hill")).tension
    assert np.allclose(np.asarray(lti), np.asarray(hill), rtol=1e-9)


def test_the_choice_at_the_edges_cli_and_api(capsys):
    """--paths on the plan-like commands and paths= in the API, named in the outputs."""
    import json

    from pineye.cli import main
    from pineye.surgery.planning import plan, simulate

    assert main(["plan", "--deviation", "20", "--exo", "--paths", "wrapped", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["paths"] == "wrapped" and d["force_law"] == "lti"
    straight = plan(20, "exo", paths="straight")
    assert straight.paths == "straight"
    # the wrapped LR lies on the sclera: a different plant, a different dose
    assert abs(d["recession_mm"] - straight.recession_mm) > 0.05
    s = simulate(8.0, 20, "exo", paths="wrapped")
    assert s.paths == "wrapped"
    assert main(["simulate", "--recession", "8", "--deviation", "20", "--exo", "--paths",
                 "wrapped"]) == 0
    assert "muscle paths wrapped" in capsys.readouterr().out
    assert main(["plan", "--deviation", "20", "--exo", "--paths", "curved"]) == 2
    with pytest.raises(InputError, match="paths"):
        plan(20, "exo", paths="curved")


_paths_at = jax.jit(jax.vmap(ellipsoid_path, in_axes=(0, 0, None, None)))


def test_ellipsoid_path_is_the_geodesic_over_the_field():
    """pineye's wrap on the -9 D ellipsoid (13.6 x 12.9 x 12.5 mm) against geodesic shooting
    (pineye.interop.geodesic, scipy: an independent solver), every muscle, active pulleys as
    the plant places them, at primary gaze and the corners of the +-35 deg field: lengths and
    moment arms within 0.1 % (measured: 2e-13 and 6e-11; the plane section was 0.6 % recti
    and 3 % IO off in moment arm). benchmarks/wrap_ellipsoid.py prints the table."""
    import math

    from pineye.interop.geodesic import numerical_path
    from pineye.model.pulley import pulley_positions

    p = load_patient("pineye/data/patients/myopic_-9D.urdf").patient
    worst_l = worst_arm = 0.0
    for h, v in ((0, 0), (35, 35), (35, -35), (-35, 35), (-35, -35)):
        R = rotation_from_fick(math.radians(h), math.radians(v))
        pulley_g = pulley_positions(R, p) @ R
        w = _paths_at(pulley_g, p.insertion, p.globe_centre, p.semi_axes)
        for i in range(6):
            g = numerical_path(pulley_g[i], p.insertion[i], p.globe_centre, p.semi_axes)
            assert bool(w.wrapped[i]) == (g.arc_m > 0) and g.residual_m < 1e-12
            # the shooting is a solve of the protocol: CONVERGED, its residual the miss (m);
            # a straight path is no solve (0 iterations)
            assert g.status_of() == Status.CONVERGED and g.residual == g.residual_m
            assert (g.iterations > 0) == bool(w.wrapped[i])
            worst_l = max(worst_l, abs(float(w.length[i]) - g.length) / g.length)
            worst_arm = max(worst_arm, float(np.linalg.norm(np.asarray(w.moment_arm[i])
                                                            - g.moment_arm)
                                             / np.linalg.norm(g.moment_arm)))
    print(f"\noracle | ellipsoid wrapping (-9 D, +-35 deg), length vs geodesic shooting | "
          f"{worst_l:.2e} | 0.001")
    print(f"oracle | ellipsoid wrapping (-9 D, +-35 deg), moment arm vs geodesic shooting | "
          f"{worst_arm:.2e} | 0.001")
    assert worst_l < 1e-3 and worst_arm < 1e-3
    assert worst_l < 1e-10 and worst_arm < 1e-6  # what the method reaches (K = 6)
