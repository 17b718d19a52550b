"""optimistix.Newton against pineye's own Newton on SO(3) for the equilibrium gaze: compile
time, warm time and the answer, in one process (the load average is printed with them).

The root problem for optimistix is tau_net(exp(hat(delta)) R0) = 0 in the rotation vector
delta (rad), from delta = 0, with its Jacobian by forward mode (optimistix.Newton, lineax LU);
pineye's loop steps on the rotation itself (exp map, orthonormalised, trust cap 0.15 rad).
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
        t = time.perf_counter()
        compiled = jax.jit(f).lower(a, p).compile()
        t_compile = time.perf_counter() - t
        R = jax.block_until_ready(compiled(a, p))
        warm = []
        for _ in range(30):
            t = time.perf_counter()
            jax.block_until_ready(compiled(a, p))
            warm.append(time.perf_counter() - t)
        results[name] = np.asarray(R)
        print(f"{name:22s} compile {t_compile:6.2f} s, warm median {1e3 * np.median(warm):.3f} ms")
    diff = np.max(np.abs(results["own Newton on SO(3)"] - results["optimistix.Newton"]))
    print(f"max |R_own - R_optimistix| = {diff:.2e}")


if __name__ == "__main__":
    main()
