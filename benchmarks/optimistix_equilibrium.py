"""optimistix against pineye's own loops: compile time, warm time and the answer, in one
process (the load average is printed with them).

1. The equilibrium gaze: optimistix.Newton against pineye's own Newton on SO(3). The root
   problem for optimistix is tau_net(exp(hat(delta)) R0) = 0 in the rotation vector delta
   (rad), from delta = 0, with its Jacobian by forward mode (optimistix.Newton, lineax LU);
   pineye's loop steps on the rotation itself (exp map, orthonormalised, trust cap 0.15 rad).
2. The own-position fixed point of a comitant eye (25 PD exotropia, the nine gazes of the
   table, vmapped): optimistix.FixedPointIteration on the eye's abduction h (rad; the map
   depends on the iterate only through it), stopping at |Delta h| <= the protocol's
   tolerance, against :func:`pineye.solvers.versions.own_position_gaze`.

Run: ``python benchmarks/optimistix_equilibrium.py``.
"""

from __future__ import annotations

import os
import time

import numpy as np


def main() -> None:
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from pineye.model.plant import net_torque
    from pineye.model.rotations import exp_so3
    from pineye.solvers.activation import activations_holding_gaze
    from pineye.solvers.equilibrium import TORQUE_TOLERANCE_NM, equilibrium_without_tangent
    from pineye.solvers.versions import listing_rotation
    from pineye.surgery import arguments

    p = arguments.resolve_patient(None).patient
    a = jnp.asarray(activations_holding_gaze(listing_rotation(0.3, 0.1), p).activations)

    def own(a, p):
        return equilibrium_without_tangent(a, p, jnp.eye(3)).rotation

    def with_optimistix(a, p):
        def fn(delta, _):
            return net_torque(exp_so3(delta) @ jnp.eye(3), a, p) * 1e3  # N·mm

        sol = optx.root_find(fn, optx.Newton(rtol=0.0, atol=TORQUE_TOLERANCE_NM * 1e3),
                             jnp.zeros(3), max_steps=60, throw=False)
        return exp_so3(sol.value)

    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    results = {}
    for name, f in (("own Newton on SO(3)", own), ("optimistix.Newton", with_optimistix)):
        results[name] = np.asarray(timed(name, f, a, p))
    diff = np.max(np.abs(results["own Newton on SO(3)"] - results["optimistix.Newton"]))
    print(f"max |R_own - R_optimistix| = {diff:.2e}")
    own_position()


def timed(name, f, *args):
    """Compile f for args, run it once, then 200 warm runs: prints the compile time and the
    warm median; returns its value."""
    import jax

    t = time.perf_counter()
    compiled = jax.jit(f).lower(*args).compile()
    t_compile = time.perf_counter() - t
    value = jax.block_until_ready(compiled(*args))
    warm = []
    for _ in range(200):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        warm.append(time.perf_counter() - t)
    print(f"{name:34s} compile {t_compile:6.2f} s, warm median {1e3 * np.median(warm):.3f} ms")
    return value


def own_position() -> None:
    """Section 2 of the module docstring."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    from pineye.model.innervation import composed_command
    from pineye.solvers.boxqp import gaze_activations
    from pineye.solvers.equilibrium import equilibrium_without_tangent
    from pineye.solvers.versions import (clinical_fick, eye_command, listing_rotation_array,
                                         nine_gaze_positions, own_position_gaze)
    from pineye.solving import TOLERANCES
    from pineye.surgery.cases import eyes_in_version, unilateral_case

    case = unilateral_case(25.0, "exo")
    e = eyes_in_version(case)[0]
    pos = nine_gaze_positions()
    h = np.array([g.horizontal_deg for g in pos])
    v = np.radians([g.vertical_deg for g in pos])
    start, acts, _, _ = eye_command(e, h, np.degrees(v), case.cache())
    args = (e.healthy, e.eye, jnp.asarray(case.alpha), jnp.asarray(case.tone),
            jnp.asarray(acts), jnp.asarray(start), jnp.asarray(v))

    def own(healthy, eye, alpha, tone, commands, starts, elevations):
        return jax.vmap(own_position_gaze, in_axes=(None, None, None, None, 0, 0, 0))(
            healthy, eye, alpha, tone, commands, starts, elevations).fick_rad

    def with_optimistix(healthy, eye, alpha, tone, commands, starts, elevations):
        s = healthy.side

        def one(command, start, elevation):
            def gaze(h):
                Ro = listing_rotation_array(h, elevation, s)
                own_cmd = gaze_activations(healthy, alpha, tone, Ro)[2]
                return clinical_fick(equilibrium_without_tangent(
                    composed_command(command, own_cmd), eye, Ro).rotation, s)

            h0 = clinical_fick(equilibrium_without_tangent(command, eye, start).rotation, s)[0]
            sol = optx.fixed_point(lambda x, _: gaze(x)[0],
                                   optx.FixedPointIteration(rtol=0.0,
                                                            atol=TOLERANCES.own_position_rad),
                                   h0, max_steps=TOLERANCES.own_position_max_iterations,
                                   throw=False)
            return gaze(sol.value)

        return jax.vmap(one)(commands, starts, elevations)

    print("own-position fixed point, nine gazes, 25 PD exotropia")
    mine = np.asarray(timed("own fixed point (lax.while_loop)", own, *args))
    theirs = np.asarray(timed("optimistix.FixedPointIteration", with_optimistix, *args))
    print(f"max |fick_own - fick_optimistix| = {np.max(np.abs(mine - theirs)):.2e} rad")


if __name__ == "__main__":
    main()
