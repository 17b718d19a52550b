"""Compile time and warm run time of the compiled planner against the host pipeline's
kernels, in one process (ratios are robust to the machine's load, which is printed).

Run: ``python benchmarks/planner_compile.py``. For each program: the seconds to trace and
compile it (``jit(...).lower(...).compile()``), its HLO size, and the warm median (ms).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np


def _timed(f, *a, repeats=1, **k):
    import jax

    t = time.perf_counter()
    for _ in range(repeats):
        out = jax.block_until_ready(f(*a, **k))
    return (time.perf_counter() - t) / repeats, out


def main() -> None:
    import jax
    import jax.numpy as jnp

    from pineye.surgery import arguments, calibrations, kernels, planner, planning, stepwise
    from pineye.surgery.pathology import FORCE_RATIO_RANGE
    from pineye.solvers.activation import jit_gaze_qp

    pm = arguments.resolve_patient(None)
    p = pm.patient
    tone = calibrations.default_tone()
    mask = stepwise.MUSCLE_MASKS["LR"]
    target = math.atan(0.25)
    args = (p, target, mask, mask, np.asarray(FORCE_RATIO_RANGE), 10.0, 1e-3, tone)
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    for comitant in (True, False):
        t = time.perf_counter()
        lowered = planner.jit_plan_program.lower(*args, comitant=comitant)
        t_trace = time.perf_counter() - t
        t = time.perf_counter()
        compiled = lowered.compile()
        t_compile = time.perf_counter() - t
        ops = lowered.as_text().count("\n")
        warm = [_timed(compiled, *args)[0] for _ in range(20)]
        print(f"plan program comitant={comitant}: trace {t_trace:.1f} s, compile "
              f"{t_compile:.1f} s, {ops} lines of StableHLO, warm median "
              f"{1e3 * np.median(warm):.2f} ms")
    acts = jnp.asarray(np.full(6, tone))
    t = time.perf_counter()
    planning.plan_reference(pm, "LR", "exo", 25.0, 10.0, "comitant", alpha=1e-3, tone=tone,
                            tone_source="")
    print(f"host pipeline (comitant), first call (its kernels compile): "
          f"{time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    planning.plan_reference(pm, "LR", "exo", 25.0, 10.0, "overacting", alpha=1e-3, tone=tone,
                            tone_source="")
    print(f"host pipeline (overacting), first call after it: {time.perf_counter() - t:.1f} s")
    warm = [_timed(planning.plan_reference, pm, "LR", "exo", 25.0, 10.0, "comitant",
                   alpha=1e-3, tone=tone, tone_source="")[0] for _ in range(20)]
    print(f"host pipeline (comitant) warm median {1e3 * np.median(warm):.2f} ms")
    del acts, kernels, jit_gaze_qp


if __name__ == "__main__":
    main()
