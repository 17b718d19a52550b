"""Where a warm plan's time goes: each step of ``pineye.plan(d, "exo")`` timed by wrapping
the functions the planner calls (cumulative wall time per call, ms, median over plans of
15-35 PD), and the number of JAX dispatches outside compiled programs (eager primitives).

Run: ``python benchmarks/plan_breakdown.py [n]``. Prints the load average with the figures.
"""

from __future__ import annotations

import os
import sys
import time
from collections import defaultdict

import numpy as np


def main(n: int = 30) -> None:
    import jax
    import pineye.surgery.planning as P

    P.plan(25.0, "exo")  # compile
    spent = defaultdict(list)
    calls = defaultdict(int)

    def wrap(module, name, label=None, block=False):
        f = getattr(module, name)
        label = label or name

        def timed(*a, **k):
            t = time.perf_counter()
            out = f(*a, **k)
            if block:
                out = jax.block_until_ready(out)
            spent[label].append(time.perf_counter() - t)
            calls[label] += 1
            return out

        setattr(module, name, timed)
        return f

    names = [n_ for n_ in ("resolve_tone", "check_solver_input", "resolve_patient",
                           "healthy_activations", "explain_deviation", "comitant_command",
                           "fit_planned_recession", "simulate_recessions",
                           "plan_for_pathology", "plan_compiled", "plan_reference",
                           "read_recession_fit", "_read_simulations", "_assemble_plan") if hasattr(P, n_)]
    originals = {name: wrap(P, name) for name in names}
    for name in ("jit_simulate_recessions", "jit_recession_chord"):
        if hasattr(P, name):
            originals[name] = wrap(P, name, block=True)
    try:
        import pineye.surgery.planner as planner

        wrap(planner, "jit_plan_program", "jit_plan_program (one program)", block=True)
    except ImportError:  # before the compiled planner
        pass
    # count eager primitive dispatches
    from jax._src import dispatch
    eager = [0]
    orig_apply = dispatch.apply_primitive

    def counting(prim, *a, **k):
        eager[0] += 1
        return orig_apply(prim, *a, **k)

    dispatch.apply_primitive = counting
    totals = []
    for d in np.linspace(15.0, 35.0, n):
        t = time.perf_counter()
        P.plan(float(d), "exo")
        totals.append(time.perf_counter() - t)
    dispatch.apply_primitive = orig_apply
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; {n} warm plans")
    print(f"{'step':28s} {'calls/plan':>10s} {'ms/plan (median)':>18s}")
    print(f"{'plan (total)':28s} {1:>10d} {1e3 * np.median(totals):18.3f}")
    for label, ts in spent.items():
        per = calls[label] / n
        t = np.asarray(ts).reshape(n, -1).sum(axis=1) if len(ts) % n == 0 else np.asarray(ts)
        print(f"{label:28s} {per:10.1f} {1e3 * np.median(t):18.3f}")
    print(f"eager JAX primitives per plan: {eager[0] / n:.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30)
