"""pineye speed benchmark: the single entry point (also ``pineye bench``).

Measures, on this machine, in one run:

- cold start: a fresh ``python -c "import pineye.surgery.planning as p; p.plan(25,'exo')"`` timed
  from process start to exit (interpreter, imports, patient load, JIT compilation, the plan),
  without and (optionally) with JAX's persistent compilation cache;
- warm full plans: ``plan(d, "exo")`` for deviations spread over 15-35 PD, median and
  spread, and each step's share from ``Plan.steps``;
- a batch of virtual patients planned at once (:mod:`pineye.surgery.batch`);
- the sensitivity study (:func:`pineye.studies.sensitivity.run_sensitivity_study`) when it
  is available, else "n/a (not available)";
- the gradient-free baseline (:mod:`pineye.surgery.baseline`) against the gradient pipeline: wall
  times, work, and agreement of the plans;
- fresh command-line processes (``python -m pineye``): ``--help``, ``plan --help``, ``plan``
  on an empty and on a filled compilation cache, and ``serve`` until its ``/healthz`` says
  warm (twice on that cache: the first start compiles the page's other procedures);
- peak memory (VmHWM of this process, ru_maxrss of the cold-start process; tracemalloc peak of
  the Python heap during one batch).

Nothing is asserted: the numbers are printed (``--json`` for machine-readable output,
``--out FILE`` to also write them, refusing to overwrite without ``--force``).

    python benchmarks/run.py                 # the full benchmark (about two minutes)
    python benchmarks/run.py --quick         # smoke-test sizes
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..records import to_json_text
from .common import output_file
from ..errors import InputError, SolverError

COLD_COMMAND = "import pineye.surgery.planning as p; p.plan(25,'exo')"
IMPORT_COMMAND = "import pineye.surgery.planning"
_LOG_PATTERNS = {  # JAX_LOG_COMPILES=1 lines: what, and the regex of (function, seconds)
    "xla_compile_s": r"Finished XLA compilation of jit\((?P<fn>[^)]*)\) in (?P<s>[0-9.eE+-]+) sec",
    "lower_s": r"Finished jaxpr to MLIR module conversion jit\((?P<fn>[^)]*)\) in "
               r"(?P<s>[0-9.eE+-]+) sec",
    "trace_s": r"Finished tracing (?:\+ transforming )?(?P<fn>\S+) for \w+ in "
               r"(?P<s>[0-9.eE+-]+) sec",
}
TARGETS = {  # the targets on a 2-core machine
    "cold_start_s": 10.0,  # fresh process, no compilation cache
    "fresh_plan_cached_s": 3.0,  # fresh `pineye plan`, compilation cache filled
    "warm_plan_ms": 2.0,
    "batch_1000_s": 0.2,
    "sensitivity_s": 3.0,
    "uncertainty_s": 0.3,  # 1,000 draws x the default window's options
    "memory_mb": 1024.0,  # peak RSS of the benchmark process
    "serve_ready_s": 5.0,  # fresh `pineye serve` answering warm, compilation cache filled
}
# Fresh processes of the command line (python -m pineye ...): what a user waits for.
CLI_COMMANDS = {
    "help": ["--help"],
    "plan_help": ["plan", "--help"],
    "plan": ["plan", "--deviation", "25", "--exo"],
}
# The reference's figures shown as ratios (reference / this code: > 1 means this code is
# faster): (label, key path into the results).
RATIO_ROWS = (
    ("cold start, no compilation cache", ("cold_start", "wall_s", "median")),
    ("cold start, compilation cache filled", ("cold_start_cached", "wall_s", "median")),
    ("warm full plan, median", ("warm_plan", "wall_s", "median")),
    ("batch of patients, warm", ("batch", "wall_s")),
    ("sensitivity study, 2nd call", ("sensitivity", "wall_s")),
    ("peak memory of the benchmark process", ("memory", "benchmark_process_max_rss_mb")),
)
# the reference implementation's reported time for one full three-step pipeline (workstation)
REFERENCE_PIPELINE_S = 18.3
RECESSION_AGREEMENT_MM = 1e-3
FORCE_RATIO_AGREEMENT_REL = 1e-6
STEPS = ("activation", "pathology", "recession", "simulation")


# ----------------------------------------------------------------------------- machine


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(module: str) -> str:
    try:
        mod = __import__(module)
    except ImportError:
        return "not installed"
    return str(getattr(mod, "__version__", "unknown"))


def machine_info() -> dict:
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = []
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": affinity,
        "load_average_at_start": load,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "pinocchio": _version("pinocchio"),
        "proxsuite": _version("proxsuite"),
        "jax_compilation_cache_dir": os.environ.get("JAX_COMPILATION_CACHE_DIR", ""),
    }


# ----------------------------------------------------------------------------- measurements


def _spread(values) -> dict:
    v = sorted(float(x) for x in values)
    q = statistics.quantiles(v, n=4, method="inclusive") if len(v) > 1 else [v[0]] * 3
    return {"n": len(v), "median": statistics.median(v), "q1": q[0], "q3": q[2],
            "iqr": q[2] - q[0], "min": v[0], "max": v[-1]}


def parse_compile_log(text: str) -> dict:
    """Totals (s) of JAX's compile log (JAX_LOG_COMPILES=1): XLA compilation, lowering and
    tracing, the number of XLA programs, and the largest XLA compilations by function."""
    import re

    out, per_fn = {}, {}
    for key, pattern in _LOG_PATTERNS.items():
        total = 0.0
        for m in re.finditer(pattern, text):
            total += float(m.group("s"))
            if key == "xla_compile_s":
                per_fn[m.group("fn")] = per_fn.get(m.group("fn"), 0.0) + float(m.group("s"))
        out[key] = total
    out["xla_programs"] = len(re.findall(_LOG_PATTERNS["xla_compile_s"], text))
    out["largest"] = dict(sorted(per_fn.items(), key=lambda kv: -kv[1])[:6])
    return out


def measure_cold_start(cache_dir: str | None = None, repeats: int = 1,
                       command: str = COLD_COMMAND) -> dict:
    """Wall time (s), CPU time (user + sys, s) and peak RSS (MB) of fresh processes running
    ``command``, and the compile log of the last one (JAX_LOG_COMPILES=1, parsed).

    Without ``cache_dir`` the persistent compilation cache is switched off for the child
    (whatever the caller's environment says); with it, the child first calls
    :func:`pineye.cli.compile_cache.enable` on it, the cache is filled by one unmeasured run and
    every measured run reads it. CPU time is reported because a
    shared machine's load stretches the wall time (two cores, several processes)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT_CACHE")
           and k != "JAX_COMPILATION_CACHE_DIR"}
    if cache_dir is not None:  # pineye.cli.compile_cache.enable(), then the command
        command = f"import pineye.cli.compile_cache as c; c.enable({str(cache_dir)!r}); " + command
    repo = str(Path(__file__).resolve().parent.parent.parent)  # the checkout holding pineye/
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["JAX_LOG_COMPILES"] = "1"  # log lines only; they do not change what is compiled

    def once():
        with tempfile.TemporaryFile() as err_file:
            t0 = time.perf_counter()
            proc = subprocess.Popen([sys.executable, "-c", command], env=env,
                                    stdout=subprocess.DEVNULL, stderr=err_file)
            _, status, usage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - t0
            proc.returncode = os.waitstatus_to_exitcode(status)
            err_file.seek(0)
            err = err_file.read().decode(errors="replace")
        if proc.returncode != 0:
            raise SolverError(f"cold-start process failed ({proc.returncode}): {err[-500:]}")
        return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, err  # kB

    if cache_dir is not None:
        once()  # fill the cache
    runs = [once() for _ in range(max(1, repeats))]
    return {"wall_s": _spread([r[0] for r in runs]), "cpu_s": _spread([r[1] for r in runs]),
            "max_rss_mb": max(r[2] for r in runs), "cached": cache_dir is not None,
            "compile_log": parse_compile_log(runs[-1][3])}


def measure_cli(cache_dir: str) -> dict:
    """Wall time (s) of fresh ``python -m pineye`` processes: ``--help``, ``plan --help`` and
    ``plan --deviation 25 --exo`` twice on the compilation cache ``cache_dir`` (the first run
    fills it, the second is what every later command costs), with the number of XLA programs
    each plan process compiled (JAX_LOG_COMPILES=1: with the cache filled they are loaded, not
    compiled, but still logged)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT_CACHE")
           and k not in ("JAX_COMPILATION_CACHE_DIR", "PINEYE_NO_COMPILE_CACHE")}
    repo = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PINEYE_JAX_CACHE_DIR"] = str(cache_dir)
    env["JAX_LOG_COMPILES"] = "1"

    def once(argv):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pineye", *argv], env=env,
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SolverError(f"pineye {' '.join(argv)} failed ({proc.returncode}): "
                              f"{proc.stderr[-500:]}")
        return wall, proc.stderr

    out = {}
    for name in ("help", "plan_help"):
        out[name + "_s"] = once(CLI_COMMANDS[name])[0]
    wall, err = once(CLI_COMMANDS["plan"])
    out["plan_first_s"], out["plan_first_compile_log"] = wall, parse_compile_log(err)
    wall, err = once(CLI_COMMANDS["plan"])
    out["plan_cached_s"], out["plan_cached_compile_log"] = wall, parse_compile_log(err)
    out["serve_first_s"] = measure_serve(env)  # fills the cache with the page's programs
    out["serve_ready_s"] = measure_serve(env)
    return out


SERVE_TIMEOUT_S = 600.0


def measure_serve(env: dict) -> float:
    """Seconds from starting ``python -m pineye serve`` (a free loopback port, its warm-up on)
    until ``/healthz`` answers ``"warm": true``: the server compiled (or loaded) what a plan
    page runs and answers plans in milliseconds. The process is stopped after."""
    import json as json_module
    import socket
    import urllib.request

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "pineye", "serve", "--port", str(port),
                             "--log-level", "warning"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while time.perf_counter() - t0 < SERVE_TIMEOUT_S:
            if proc.poll() is not None:
                raise SolverError(f"pineye serve exited ({proc.returncode}) before it was ready")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5) as r:
                    if json_module.loads(r.read()).get("warm"):
                        return time.perf_counter() - t0
            except OSError:
                pass
            time.sleep(0.05)
        raise SolverError(f"pineye serve was not ready within {SERVE_TIMEOUT_S:.0f} s")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# A process that runs one command for the benchmark and reports its output (a JSON line in,
# one out): started before the benchmark grows, so that what it starts does not inherit the
# benchmark's peak RSS (Linux keeps a process's ru_maxrss across fork and exec: a child of a
# 1 GB process reports at least 1 GB as its own peak).
_LAUNCHER = ("import json, subprocess, sys\n"
             "job = json.loads(sys.stdin.readline())\n"
             "p = subprocess.run(job['argv'], env=job['env'], cwd=job['cwd'],\n"
             "                   capture_output=True, text=True)\n"
             "sys.stdout.write(json.dumps([p.returncode, p.stdout, p.stderr]))\n")


def start_launcher() -> subprocess.Popen:
    """The launcher (above) waiting for its command; start it while this process is small."""
    return subprocess.Popen([sys.executable, "-c", _LAUNCHER], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def run_launched(launcher: subprocess.Popen, argv: list[str], env: dict, cwd: str):
    """(return code, stdout, stderr) of ``argv`` run by ``launcher`` (one command each)."""
    out, _ = launcher.communicate(json.dumps({"argv": argv, "env": env, "cwd": cwd}) + "\n")
    return json.loads(out)


def measure_reference(python: str, argv: list[str],
                      launcher: subprocess.Popen | None = None) -> dict:
    """The reference code's own benchmark (``python -m pineye bench --json`` of the
    interpreter whose environment holds it), run with the same sizes in this run; its JSON.
    It runs in the caller's environment: XLA_FLAGS as they were before :mod:`pineye.model`
    added its flag (the reference code makes its own choice of XLA flags). ``launcher``: a
    :func:`start_launcher` process started at the beginning of the run, which starts it (so
    that its peak memory is its own); None: started from this process."""
    from pineye.model import CALLERS_XLA_FLAGS

    code = "import sys; from pineye.cli import main; sys.exit(main(sys.argv[1:]))"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "XLA_FLAGS")}
    if CALLERS_XLA_FLAGS is not None:
        env["XLA_FLAGS"] = CALLERS_XLA_FLAGS
    command = [python, "-c", code, "bench", *argv, "--json"]
    returncode, stdout, stderr = run_launched(launcher or start_launcher(), command, env,
                                              tempfile.gettempdir())
    if returncode != 0:
        raise SolverError(f"the reference benchmark ({python}) failed ({returncode}): "
                          f"{stderr[-500:]}")
    return json.loads(stdout[stdout.index("{"):])


def _at(tree, path):
    for key in path:
        if not isinstance(tree, dict) or tree.get(key) is None:
            return None
        tree = tree[key]
    return float(tree) if isinstance(tree, (int, float)) else None


def reference_ratios(results: dict, reference: dict) -> list[dict]:
    """One row per figure both runs have: the reference's value, this code's, and the ratio
    reference / this (> 1: this code is faster or smaller)."""
    rows = []
    for label, path in RATIO_ROWS:
        mine, ref = _at(results, path), _at(reference, path)
        if mine is None or ref is None or mine <= 0:
            continue
        rows.append({"figure": label, "reference": ref, "this": mine, "ratio": ref / mine,
                     "unit": "MB" if "memory" in path else "s"})
    return rows


def measure_warm_plans(n: int, lo: float = 15.0, hi: float = 35.0) -> dict:
    """n warm plans at deviations evenly spread over [lo, hi] PD (exotropia, LR)."""
    import numpy as np

    from pineye.surgery import planning

    t0 = time.perf_counter()
    planning.plan(25.0, "exo")  # compiles in this process; not part of the warm numbers
    first = time.perf_counter() - t0
    deviations = np.linspace(lo, hi, n) if n > 1 else np.array([25.0])
    timed = STEPS + ("program",)  # "program": the compiled planner, which runs the four
    walls, steps = [], {s: [] for s in timed}
    iterations = {s: [] for s in STEPS}
    for d in deviations:
        t = time.perf_counter()
        p = planning.plan(float(d), "exo")
        walls.append(time.perf_counter() - t)
        for s in timed:
            info = p.steps.get(s)
            steps[s].append((info.wall_time_s if info is not None else None) or 0.0)
        for s in STEPS:  # a step inside the program has its iterations, not its own time
            iterations[s].append(p.steps[s].iterations)
    typical = statistics.median(walls)  # shares of the median plan (one slow plan, e.g. a
    share = {s: statistics.median(steps[s]) / typical for s in timed}  # fallback, aside)
    share["other"] = 1.0 - sum(share.values())
    return {
        "deviations_pd": [float(d) for d in deviations],
        "first_plan_in_process_s": first,
        "wall_s": _spread(walls),
        "step_median_s": {s: statistics.median(steps[s]) for s in timed},
        "step_share": share,
        "step_iterations_median": {s: statistics.median(iterations[s]) for s in STEPS},
    }


def measure_batch(n: int, seed: int = 0) -> dict:
    """Plan n virtual patients at once, twice: the first call compiles (for this batch
    shape), the second (a new cohort of the same size) is the warm figure."""
    import tracemalloc

    from pineye.surgery import arguments, batch, calibrations

    base = arguments.resolve_patient(None).patient
    t0 = time.perf_counter()
    cohort = batch.virtual_patients(base, n, seed=seed)
    first = batch.plan_cohort(cohort)
    first_wall = time.perf_counter() - t0
    cohort = batch.virtual_patients(base, n, seed=seed + 1)
    warm = batch.plan_cohort(cohort)
    # The alternative activation step: every QP through proxsuite, one by one.
    batch.batch_activations(cohort.patients, tone=calibrations.default_tone(), qp="loop")  # warm-up
    t0 = time.perf_counter()
    _, loop_ok, _, _ = batch.batch_activations(cohort.patients, tone=calibrations.default_tone(),
                                               qp="loop")
    loop_s = time.perf_counter() - t0
    tracemalloc.start()
    batch.plan_cohort(cohort)
    _, heap_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    ok = warm.converged
    return {
        "n": n,
        "first_call_s": first_wall,
        "first_call_converged": int(first.converged.sum()),
        "wall_s": warm.wall_time_s,
        "per_patient_ms": 1e3 * warm.wall_time_s / n,
        "steps_s": {k: s.wall_time_s for k, s in warm.steps.items()},
        "qp_fallbacks": int((warm.qp_iterations > 0).sum()),
        "qp_loop_s": loop_s,
        "qp_loop_solved": int(loop_ok.sum()),
        "physical": int(cohort.physical.sum()),
        "converged": int(ok.sum()),
        "failed_at": {
            "activation": int((~warm.activation_ok).sum()),
            "pathology": int((~warm.pathology_converged).sum()),
            "recession": int((~warm.recession_converged).sum()),
            "simulation": int((~warm.residual_ok).sum()),
        },
        "max_abs_residual_pd": float(abs(warm.residual_pd[ok]).max()) if ok.any() else None,
        "recession_mm_range": ([float(warm.recession_mm[ok].min()),
                                float(warm.recession_mm[ok].max())] if ok.any() else None),
        "python_heap_peak_mb": heap_peak / 2**20,
    }


def measure_baseline(n: int, lo: float = 15.0, hi: float = 35.0, cost_batch: int = 1000) -> dict:
    """Gradient-free vs gradient pipeline on n deviations (three steps each)."""
    import jax.numpy as jnp
    import numpy as np

    from pineye.surgery import arguments, baseline, planning
    from pineye.units import rad_from_pd

    baseline.baseline_plan(25.0, "exo")  # compile the baseline's jitted primal functions
    pm = arguments.resolve_patient(None)
    mask = jnp.eye(6)[0]
    rows = []
    for d in (np.linspace(lo, hi, n) if n > 1 else np.array([25.0])):
        d = float(d)
        p = planning.plan(d, "exo", pathology="overacting")  # the baseline's pathology
        grad_s = sum(p.steps[s].wall_time_s or 0.0
                     for s in ("activation", "pathology", "recession", "program") if s in p.steps)
        b = baseline.baseline_plan(d, "exo")
        work = baseline.gradient_pipeline_work(
            pm.patient, jnp.asarray([p.healthy_activations[m] for m in p.healthy_activations]),
            mask, rad_from_pd(d), p.steps["recession"].iterations)
        rows.append({
            "deviation_pd": d,
            "gradient_s": grad_s,
            "baseline_s": b.wall_time_s,
            "baseline_steps_s": {k: s.wall_time_s for k, s in b.steps.items()},
            "baseline_torque_evaluations": b.torque_evaluations,
            "baseline_pathology_evaluations": b.pathology_torque_evaluations,
            "baseline_recession_evaluations": b.recession_torque_evaluations,
            "baseline_equilibrium_solves": b.pathology_equilibrium_solves,
            "gradient_torque_passes": work.torque_passes,
            "gradient_pathology_iterations": work.pathology_iterations,
            "gradient_equilibrium_newton_iterations": work.equilibrium_newton_iterations,
            "gradient_recession_iterations": work.recession_iterations,
            "recession_difference_mm": abs(b.recession_mm - p.recession_mm),
            "force_ratio_difference_rel": abs(b.force_ratio - p.force_ratio) / abs(p.force_ratio),
        })
    med = lambda key: statistics.median(r[key] for r in rows)  # noqa: E731
    max_dr = max(r["recession_difference_mm"] for r in rows)
    max_dk = max(r["force_ratio_difference_rel"] for r in rows)
    return {
        "rows": rows,
        "gradient_s_median": med("gradient_s"),
        "baseline_s_median": med("baseline_s"),
        "time_ratio": med("baseline_s") / med("gradient_s"),
        "baseline_evaluations_median": med("baseline_torque_evaluations"),
        "gradient_passes_median": med("gradient_torque_passes"),
        "work_ratio": med("baseline_torque_evaluations") / med("gradient_torque_passes"),
        "cost_per_evaluation_us": _torque_costs(cost_batch),
        "max_recession_difference_mm": max_dr,
        "max_force_ratio_difference_rel": max_dk,
        "same_plan": bool(max_dr <= RECESSION_AGREEMENT_MM
                          and max_dk <= FORCE_RATIO_AGREEMENT_REL),
    }


def _torque_costs(n: int = 1000, repeats: int = 20) -> dict:
    """Compute cost (µs) of one primal net torque and of one torque-and-Jacobian (3 forward
    passes), measured batched so that dispatch overhead does not hide it."""
    import jax
    import jax.numpy as jnp

    from pineye.surgery import arguments, batch, stepwise
    from pineye.solvers.equilibrium import torque_and_jacobian
    from pineye.model.plant import net_torque

    pm = arguments.resolve_patient(None)
    acts = jnp.tile(jnp.asarray(stepwise.healthy_activations(pm).activations), (n, 1))
    patients = batch.virtual_patients(pm.patient, n, seed=0).patients
    out = {}
    for name, f in (("net_torque", net_torque), ("torque_and_jacobian", torque_and_jacobian)):
        g = jax.jit(jax.vmap(f, in_axes=(None, 0, 0)))
        jax.block_until_ready(g(jnp.eye(3), acts, patients))
        t = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(g(jnp.eye(3), acts, patients))
        out[name] = 1e6 * (time.perf_counter() - t) / (repeats * n)
    out["batch"] = n
    return out


def measure_uncertainty(draws: int, seed: int = 0, repeats: int = 3) -> dict:
    """Wall times (s) of :func:`dose_uncertainty` for 25 PD exotropia on the bundled eye
    (the plan's default pathology): the first call with the default window (JIT compilation
    included), then the median of ``repeats`` warm calls with the default window and with
    every grid dose (0.5 mm to the cap, compiled by one call before), each with its CPU time
    (s, this process; less sensitive than the wall time to other processes) and the 1-minute
    load average before it."""
    from pineye.surgery.uncertainty import DEFAULT_WINDOW_MM, dose_uncertainty

    t0 = time.perf_counter()
    first = dose_uncertainty(25.0, "exo", draws=draws, seed=seed)
    first_s = time.perf_counter() - t0
    out = {"draws": draws, "first_call_s": first_s, "pathology": first.pathology}
    # every grid dose is another array shape: compiled here, before its warm calls
    dose_uncertainty(25.0, "exo", draws=draws, seed=seed, window_mm=None, gradient=False)
    for name, window in (("window", DEFAULT_WINDOW_MM), ("all_doses", None)):
        load = os.getloadavg()[0]
        runs, cpu = [], []
        for k in range(repeats):
            c = time.process_time()
            runs.append(dose_uncertainty(25.0, "exo", draws=draws, seed=seed + 1 + k,
                                         window_mm=window))
            cpu.append(time.process_time() - c)
        out[name] = {"options": len(runs[0].options),
                     "wall_s": statistics.median(r.wall_time_s for r in runs),
                     "cpu_s": statistics.median(cpu), "load_average": load,
                     "steps_s": {k: statistics.median(r.steps[k].wall_time_s for r in runs)
                                 for k in runs[0].steps}}
    out["best_option_mm"], out["nominal_option_mm"] = first.best_option_mm, first.nominal_option_mm
    return out


def measure_sensitivity(wait_s: float = 0.0, poll_s: float = 5.0):
    """Wall time of run_sensitivity_study(out_dir=None, progress=False), or None when
    pineye.studies.sensitivity does not exist (after waiting up to wait_s seconds)."""
    import importlib

    deadline = time.monotonic() + max(0.0, wait_s)
    while True:
        importlib.invalidate_caches()
        try:
            module = importlib.import_module("pineye.studies.sensitivity")
            study = module.run_sensitivity_study
            break
        except (ModuleNotFoundError, AttributeError) as exc:
            if isinstance(exc, ModuleNotFoundError) and exc.name not in (
                    "pineye.studies.sensitivity", "pineye.studies"):
                raise
            if time.monotonic() >= deadline:
                return None
            time.sleep(poll_s)
    t0 = time.perf_counter()
    result = study(out_dir=None, progress=False)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    study(out_dir=None, progress=False)
    second = time.perf_counter() - t0
    runs = None
    for attr in ("n_runs", "runs", "pipeline_runs"):
        value = getattr(result, attr, None)
        if isinstance(value, int):
            runs = value
            break
        if value is not None and hasattr(value, "__len__"):
            runs = len(value)
            break
    return {"first_call_s": first, "wall_s": second, "pipeline_runs": runs}


def peak_rss_mb() -> float:
    """This process's peak resident memory (MB): VmHWM of /proc/self/status (this process's
    own, from its exec on), else ru_maxrss (which on Linux also counts the peak of the
    process it was forked from)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ----------------------------------------------------------------------------- the run


def run(options) -> dict:
    launcher = start_launcher() if getattr(options, "reference", None) is not None else None
    try:
        return _run(options, launcher)
    finally:
        if launcher is not None and launcher.poll() is None:
            launcher.kill()
            launcher.wait()


def _run(options, launcher) -> dict:
    from pineye.surgery import arguments, calibrations
    from pineye.solvers.activation import DEFAULT_ALPHA

    results = {"machine": machine_info(), "targets": TARGETS,
               "model": {"tone": calibrations.default_tone(), "alpha": DEFAULT_ALPHA,
                         "patient": str(arguments.resolve_patient(None).name)},
               "reference_pipeline_s": REFERENCE_PIPELINE_S,
               "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    t_run = time.perf_counter()
    if options.skip_cold:
        results["cold_start"] = results["cold_import"] = results["cold_start_cached"] = None
    else:
        results["cold_start"] = measure_cold_start(repeats=options.cold_repeats)
        results["cold_import"] = measure_cold_start(repeats=1, command=IMPORT_COMMAND)
        if options.cold_cache:
            with tempfile.TemporaryDirectory(prefix="pineye-jax-cache-") as cache:
                results["cold_start_cached"] = measure_cold_start(cache, options.cold_repeats)
        else:
            results["cold_start_cached"] = None
    results["warm_plan"] = measure_warm_plans(options.plans)
    results["batch"] = measure_batch(options.batch, seed=options.seed)
    results["uncertainty"] = measure_uncertainty(options.batch, seed=options.seed)
    results["baseline"] = (None if options.skip_baseline
                           else measure_baseline(options.baseline, cost_batch=options.batch))
    results["sensitivity"] = (None if options.skip_sensitivity
                              else measure_sensitivity(options.sensitivity_wait))
    results["sensitivity_skipped"] = bool(options.skip_sensitivity)
    results["memory"] = {"benchmark_process_max_rss_mb": peak_rss_mb()}
    if options.skip_cold:
        results["cli"] = None
    else:
        with tempfile.TemporaryDirectory(prefix="pineye-cli-cache-") as cache:
            results["cli"] = measure_cli(cache)
    results["benchmark_wall_s"] = time.perf_counter() - t_run
    results["reference"] = None
    if getattr(options, "reference", None) is not None:
        argv = reference_argv(options)
        ref = measure_reference(str(options.reference), argv, launcher)
        results["reference"] = {"python": str(options.reference), "argv": argv,
                                "load_average_at_start": ref.get("machine", {}).get(
                                    "load_average_at_start", []),
                                "ratios": reference_ratios(results, ref)}
    _check_finite(results)
    return results


def _check_finite(tree):
    """No NaN or infinity may reach the output."""
    from pineye.checks import require_finite

    require_finite(tree, "benchmark results", RuntimeError)


# ----------------------------------------------------------------------------- the table


def _ms(s):
    return f"{s * 1e3:.2f} ms"


def _met(value, target, smaller_is_better=True):
    if value is None:
        return "n/a"
    return "yes" if (value <= target if smaller_is_better else value >= target) else "NO"


def format_table(r: dict) -> str:
    m = r["machine"]
    rows: list[tuple[str, str, str, str]] = []
    notes: list[str] = []

    def row(metric, value, target="", met=""):
        rows.append((metric, value, target, met))

    cli = r.get("cli")
    if cli is not None:
        row("fresh `pineye --help` (python -m pineye)", f"{cli['help_s']:.2f} s")
        row("fresh `pineye plan --help`", f"{cli['plan_help_s']:.2f} s")
        first, cached = cli["plan_first_compile_log"], cli["plan_cached_compile_log"]
        row("fresh `pineye plan --deviation 25 --exo`, empty cache (fills it)",
            f"{cli['plan_first_s']:.2f} s ({first['xla_programs']} XLA programs, "
            f"{first['xla_compile_s']:.1f} s compiling, summed over 2 threads)", "<= 10 s",
            _met(cli["plan_first_s"], TARGETS["cold_start_s"]))
        row("fresh `pineye plan --deviation 25 --exo`, cache filled",
            f"{cli['plan_cached_s']:.2f} s", "<= 3 s",
            _met(cli["plan_cached_s"], TARGETS["fresh_plan_cached_s"]))
        if cli.get("serve_ready_s") is not None:
            row("`pineye serve` ready (warm), first start on the cache",
                f"{cli['serve_first_s']:.2f} s")
            row("`pineye serve` ready (warm), cache filled", f"{cli['serve_ready_s']:.2f} s",
                "<= 5 s", _met(cli["serve_ready_s"], TARGETS["serve_ready_s"]))
    cold = r["cold_start"]
    if cold is None:
        row("cold start: import + first plan (fresh process)", "skipped", "<= 10 s", "n/a")
    else:
        w = cold["wall_s"]
        extra = f" (median of {w['n']})" if w["n"] > 1 else ""
        row("cold start: import + first plan (fresh process)", f"{w['median']:.2f} s{extra}",
            "<= 10 s", _met(w["median"], TARGETS["cold_start_s"]))
        row("  CPU time of that process (user + sys)", f"{cold['cpu_s']['median']:.2f} s")
        imp = r.get("cold_import")
        if imp is not None:
            row("  of which: python + import pineye.surgery.planning (wall)",
                f"{imp['wall_s']['median']:.2f} s")
        log = cold["compile_log"]
        row(f"  of which: XLA compilation, {log['xla_programs']} programs",
            f"{log['xla_compile_s']:.2f} s")
        row("  of which: tracing + lowering to MLIR", f"{log['trace_s'] + log['lower_s']:.2f} s")
        notes.append("largest XLA compilations of the cold start: " + ", ".join(
            f"{fn} {t:.2f} s" for fn, t in log["largest"].items()))
        cached = r["cold_start_cached"]
        if cached is not None:
            row("  same, persistent JAX compilation cache filled",
                f"{cached['wall_s']['median']:.2f} s (CPU {cached['cpu_s']['median']:.2f} s)",
                "<= 3 s", _met(cached["wall_s"]["median"], TARGETS["fresh_plan_cached_s"]))

    wp = r["warm_plan"]
    w = wp["wall_s"]
    row(f"warm full plan, median of {w['n']} ({wp['deviations_pd'][0]:g}-"
        f"{wp['deviations_pd'][-1]:g} PD)", _ms(w["median"]), "<= 2 ms",
        _met(w["median"], TARGETS["warm_plan_ms"] / 1e3))
    row("  spread: IQR (q1-q3) / min / max",
        f"{w['iqr'] * 1e3:.2f} ({w['q1'] * 1e3:.2f}-{w['q3'] * 1e3:.2f}) / "
        f"{w['min'] * 1e3:.2f} / {w['max'] * 1e3:.2f} ms")
    for s in STEPS + ("program",):
        if s not in wp["step_median_s"]:
            continue
        if s != "program" and not wp["step_median_s"][s] and wp["step_median_s"].get("program"):
            row(f"  step {s}: inside the compiled program, median iterations",
                f"{wp['step_iterations_median'][s]:g}")
            continue
        label = "the compiled plan program" if s == "program" else f"step {s}"
        row(f"  {label} (median; share of plan time)",
            f"{_ms(wp['step_median_s'][s])}; {100 * wp['step_share'][s]:.0f} %")
    row("  other (checks, chord, incomitance, Plan assembly): share",
        f"{100 * wp['step_share']['other']:.0f} %")
    row("  first plan in this process (JIT compile)", f"{wp['first_plan_in_process_s']:.2f} s")
    row("  speed-up over the reference (18.3 s/pipeline)",
        f"{REFERENCE_PIPELINE_S / w['median']:,.0f}x")

    b = r["batch"]
    row(f"batch of {b['n']} virtual patients, warm (vmap)", f"{b['wall_s']:.3f} s",
        "<= 0.2 s (n = 1000)",
        _met(b["wall_s"], TARGETS["batch_1000_s"]) if b["n"] >= 1000 else "n/a (n < 1000)")
    row("  per patient", f"{b['per_patient_ms']:.3f} ms")
    labels = {"activation_map": "activation maps + batched QP solve (vmap)",
              "activation_qp": f"activation QP fallbacks to proxsuite ({b['qp_fallbacks']})",
              "pathology": "pathology (vmap fit_force_ratio)",
              "recession": "recession (vmap fit_recession + chord)",
              "simulation": "residual check (vmap equilibrium)",
              "program": "the compiled plan program under vmap (QP, pathology, recession, check)"}
    for s, seconds in b["steps_s"].items():  # the steps the batch planner reports
        row(f"  {labels.get(s, s)}", f"{seconds:.3f} s")
    row(f"  alternative: {b['n']} QPs by proxsuite in a loop", f"{b['qp_loop_s']:.3f} s "
        f"({b['qp_loop_solved']}/{b['n']} solved)")
    row("  physical virtual patients (loader's checks)", f"{b['physical']}/{b['n']}")
    fails = ", ".join(f"{k} {v}" for k, v in b["failed_at"].items() if v)
    row("  converged", f"{b['converged']}/{b['n']}" + (f" (failed: {fails})" if fails else ""))
    if b["max_abs_residual_pd"] is not None:
        row("  max |residual| after r*, converged patients", f"{b['max_abs_residual_pd']:.2e} PD")
    row("  first call incl. JIT compile", f"{b['first_call_s']:.2f} s")

    u = r.get("uncertainty")
    if u is not None:
        for name, what in (("window", "default window"), ("all_doses", "every grid dose")):
            w = u[name]
            load = (f" (CPU {w['cpu_s']:.2f} s, load average {w['load_average']:.1f})"
                    if "cpu_s" in w else "")
            row(f"uncertainty of one plan: {u['draws']} draws x {w['options']} options "
                f"({what}), warm", f"{w['wall_s']:.2f} s{load}",
                "<= 0.3 s" if name == "window" else "",
                (_met(w["wall_s"], TARGETS["uncertainty_s"]) if u["draws"] >= 1000
                 else "n/a (draws < 1000)") if name == "window" else "")
        row("  steps (all doses): " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in
                                               u["all_doses"]["steps_s"].items()), "")
        row("  first call incl. JIT compile", f"{u['first_call_s']:.2f} s")

    sens = r["sensitivity"]
    if sens is None:
        value = "skipped" if r.get("sensitivity_skipped") else "n/a (not available)"
        row("sensitivity study (run_sensitivity_study)", value, "<= 3 s", "n/a")
    else:
        runs = f", {sens['pipeline_runs']} runs" if sens.get("pipeline_runs") else ""
        row("sensitivity study (run_sensitivity_study), 2nd call", f"{sens['wall_s']:.2f} s{runs}",
            "<= 3 s", _met(sens["wall_s"], TARGETS["sensitivity_s"]))
        row("  first call in this process", f"{sens['first_call_s']:.2f} s")

    bl = r["baseline"]
    if bl is None:
        row("gradient-free baseline", "skipped")
    else:
        n = len(bl["rows"])
        row(f"gradient pipeline, 3 steps (median of {n})", _ms(bl["gradient_s_median"]))
        row(f"gradient-free baseline, 3 steps (median of {n})", _ms(bl["baseline_s_median"]))
        row("  wall-time ratio baseline / gradient", f"{bl['time_ratio']:.1f}x",
            "> 1 (gradient faster)", _met(bl["time_ratio"], 1.0, smaller_is_better=False))
        row("  work: baseline torque evals / gradient passes",
            f"{bl['baseline_evaluations_median']:.0f} / {bl['gradient_passes_median']:.0f} "
            f"= {bl['work_ratio']:.1f}x")
        first = bl["rows"][len(bl["rows"]) // 2]
        row(f"  at {first['deviation_pd']:g} PD: baseline hybr solves / evals (pathology + "
            "recession)", f"{first['baseline_equilibrium_solves']} / "
            f"{first['baseline_pathology_evaluations']} + {first['baseline_recession_evaluations']}")
        row(f"  at {first['deviation_pd']:g} PD: gradient Newton steps (joint on gaze and k; "
            "r)", f"{first['gradient_pathology_iterations']}; "
            f"{first['gradient_recession_iterations']}")
        c = bl["cost_per_evaluation_us"]
        row(f"  compute cost, batched x{c['batch']}: net_torque / torque+Jacobian",
            f"{c['net_torque']:.2f} / {c['torque_and_jacobian']:.2f} us")
        row("  same plan: max |dr| / max rel |dk|",
            f"{bl['max_recession_difference_mm']:.1e} mm / "
            f"{bl['max_force_ratio_difference_rel']:.1e}", "1e-3 mm / 1e-6",
            "yes" if bl["same_plan"] else "NO")

    mem = r["memory"]
    row("peak memory: benchmark process (VmHWM)", f"{mem['benchmark_process_max_rss_mb']:.0f} MB",
        "<= 1 GB", _met(mem["benchmark_process_max_rss_mb"], TARGETS["memory_mb"]))
    if cold is not None:
        row("peak memory: cold-start process (ru_maxrss)", f"{cold['max_rss_mb']:.0f} MB")
    row(f"peak Python heap, {b['n']}-patient batch (tracemalloc)",
        f"{b['python_heap_peak_mb']:.1f} MB")

    widths = [max(len(x[i]) for x in rows + [("metric", "value", "target", "met")])
              for i in range(4)]
    fmt = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    load = "/".join(str(v) for v in m["load_average_at_start"]) or "n/a"
    header = [
        f"pineye benchmark, {r['started']}",
        f"machine: {m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), load average at "
        f"start {load}; {m['platform']}",
        f"versions: python {m['python']}, jax {m['jax']}, jaxlib {m['jaxlib']}, numpy "
        f"{m['numpy']}, scipy {m['scipy']}, pinocchio {m['pinocchio']}, proxsuite "
        f"{m['proxsuite']}",
        f"model: bundled {r['model']['patient']} eye, tone {r['model']['tone']:g}, alpha "
        f"{r['model']['alpha']:g}, active pulleys, exotropia (LR)",
        "",
        fmt(("metric", "value", "target", "met")),
        fmt(tuple("-" * w for w in widths)),
    ]
    notes.append("tracemalloc sees Python objects only, not XLA's buffers (those are in the "
                 "peak RSS)")
    footer = [""] + [f"note: {n}" for n in notes] + [
        f"benchmark wall time {r['benchmark_wall_s']:.1f} s"]
    ref = r.get("reference")
    if ref is not None:
        ref_load = "/".join(str(v) for v in ref["load_average_at_start"]) or "n/a"
        footer += ["", f"reference code, benchmarked in the same run ({ref['python']}; load "
                   f"average at its start {ref_load}); ratio = reference / this code:"]
        for x in ref["ratios"]:
            fmt_v = (lambda v: f"{v:.0f} MB") if x["unit"] == "MB" else (
                lambda v: f"{v * 1e3:.2f} ms" if v < 1 else f"{v:.2f} s")
            footer.append(f"  {x['figure']:<40} {fmt_v(x['reference']):>10} -> "
                          f"{fmt_v(x['this']):>10}  {x['ratio']:6.2f}x")
    return "\n".join(header + [fmt(x) for x in rows] + footer)


# ----------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plans", type=int, default=None,
                        help="warm plans, deviations spread over 15-35 PD (default 25; 3 "
                        "with --quick)")
    parser.add_argument("--batch", type=int, default=1000,
                        help="virtual patients planned at once (default 1000)")
    parser.add_argument("--baseline", type=int, default=5,
                        help="deviations for the gradient-free comparison (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the virtual cohort")
    parser.add_argument("--cold-repeats", type=int, default=3,
                        help="fresh processes timed for the cold start, median (default 3)")
    parser.add_argument("--no-cold-cache", dest="cold_cache", action="store_false",
                        help="do not time the cold start with a persistent JAX cache")
    parser.add_argument("--sensitivity-wait", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds for pineye.studies.sensitivity to appear")
    parser.add_argument("--skip-cold", action="store_true", help="skip the cold start")
    parser.add_argument("--skip-sensitivity", action="store_true",
                        help="skip the sensitivity study")
    parser.add_argument("--skip-baseline", action="store_true",
                        help="skip the gradient-free baseline")
    parser.add_argument("--quick", "--tiny", action="store_true",
                        help="smoke-test sizes: --plans 3 --batch 10 --baseline 1 "
                        "--skip-sensitivity --skip-cold")
    parser.add_argument("--reference", type=Path, metavar="PYTHON",
                        help="the Python interpreter of another pineye checkout (e.g. an "
                        "older release's venv/bin/python): its benchmark is run in the same "
                        "run with the same sizes and the figures are printed as ratios")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--out", type=output_file, metavar="FILE", help="also write the output here")
    parser.add_argument("--force", action="store_true", help="overwrite --out")


def reference_argv(options) -> list[str]:
    """The size flags of this run, for the reference's benchmark."""
    argv = ["--plans", str(options.plans), "--batch", str(options.batch), "--baseline",
            str(options.baseline), "--seed", str(options.seed), "--cold-repeats",
            str(options.cold_repeats)]
    for flag, on in (("--no-cold-cache", not options.cold_cache),
                     ("--skip-cold", options.skip_cold),
                     ("--skip-sensitivity", options.skip_sensitivity),
                     ("--skip-baseline", options.skip_baseline)):
        if on:
            argv.append(flag)
    return argv


# Upper bounds of the benchmark's sizes (a run beyond them takes hours).
BENCH_LIMITS = {"plans": 10_000, "batch": 100_000, "baseline": 100, "cold_repeats": 20}


def check_options(options) -> None:
    """Refuse a size outside BENCH_LIMITS (as written, before --quick replaces the sizes:
    a bad value is an error whatever else is on the line), then apply --quick."""
    from ..checks import count, number, user_path
    from ..outputs import check_outputs

    for name, hi in BENCH_LIMITS.items():
        if getattr(options, name) is not None:
            setattr(options, name,
                    count(getattr(options, name), f"--{name.replace('_', '-')}", 1, hi))
    if options.quick:  # smoke-test sizes; an explicit --plans is kept
        options.plans = 3 if options.plans is None else options.plans
        options.batch, options.baseline = 10, 1
        options.skip_sensitivity = options.skip_cold = True
    elif options.plans is None:
        options.plans = 25
    options.seed = count(options.seed, "--seed", 0, 2**32 - 1)
    options.sensitivity_wait = number(options.sensitivity_wait, "--sensitivity-wait", 0.0,
                                      3600.0, unit="s")
    if options.out is not None:
        out = user_path(options.out, "--out")
        check_outputs(out.parent, [out.name], options.force)
    if options.reference is not None:
        ref = user_path(options.reference, "--reference")
        if not (ref.is_file() and os.access(ref, os.X_OK)):
            raise InputError(f"--reference {ref}: not an executable Python interpreter")
        options.reference = ref


def execute(options) -> str:
    """Run the benchmark and return the text to print (the table, or JSON)."""
    check_options(options)
    results = run(options)
    text = to_json_text(results, indent=2) if options.json else format_table(results)
    if options.out is not None:
        from ..outputs import write_text

        write_text(options.out, text + "\n", force=options.force)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pineye bench", description=__doc__.split("\n")[0])
    add_arguments(parser)
    options = parser.parse_args(argv)
    try:
        print(execute(options))
    except (ValueError, RuntimeError, FileExistsError, OSError) as exc:
        print(f"pineye bench: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
