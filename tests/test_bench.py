"""The benchmark (pineye.cli.benchmark: `pineye bench`, benchmarks/run.py) at tiny sizes: every row is
printed and no number is NaN. No timing is asserted (speed is measured by benchmarks/run.py,
never in a test)."""

import json
import math

import pytest

# n = 3 patients: the batch shape tests/test_batch.py compiles too.
TINY = ["--plans", "3", "--batch", "3", "--baseline", "1", "--skip-sensitivity", "--skip-cold"]
ROWS = (
    "cold start: import + first plan (fresh process)",
    "warm full plan, median of 3 (15-35 PD)",
    "spread: IQR (q1-q3) / min / max",
    "step activation", "step pathology", "step recession", "step simulation",
    "the compiled plan program (median; share of plan time)",
    "other (checks, chord, incomitance, Plan assembly)",
    "first plan in this process",
    "batch of 3 virtual patients, warm (vmap)",
    "per patient",
    "the compiled plan program under vmap",  # the batch is one program: one step
    "alternative: 3 QPs by proxsuite in a loop",
    "physical virtual patients",
    "converged",
    "first call incl. JIT compile",
    "sensitivity study (run_sensitivity_study)",
    "gradient pipeline, 3 steps",
    "gradient-free baseline, 3 steps",
    "wall-time ratio baseline / gradient",
    "work: baseline torque evals / gradient passes",
    "baseline hybr solves / evals",
    "gradient Newton steps",
    "compute cost, batched",
    "same plan: max |dr| / max rel |dk|",
    "peak memory: benchmark process (VmHWM)",
    "peak Python heap, 3-patient batch (tracemalloc)",
    "machine:", "versions: python", "model: bundled", "jax", "jaxlib", "pinocchio", "proxsuite", "numpy",
)


@pytest.fixture(scope="module")
def bench():
    from pineye.cli import benchmark

    return benchmark


@pytest.fixture(scope="module")
def table(bench):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = bench.main(TINY)
    assert status == 0
    return buf.getvalue()


def test_table_has_every_row_and_no_nan(table):
    for row in ROWS:
        assert row in table, f"missing row {row!r}"
    assert "nan" not in table.lower().replace("n/a", "")
    assert "inf " not in table.lower()
    # the tiny batch converges and the baseline reaches the same plan
    line = next(ln for ln in table.splitlines() if ln.strip().startswith("converged"))
    assert "3/3" in line
    line = next(ln for ln in table.splitlines() if "same plan" in ln)
    assert line.rstrip().endswith("yes")


def test_json_via_pineye_bench_is_finite(tmp_path, capsys):
    from pineye import cli

    out = tmp_path / "bench.json"
    assert cli.main(["bench", *TINY, "--json", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert written.keys() == printed.keys()
    for key in ("machine", "warm_plan", "batch", "baseline", "memory"):
        assert printed[key] is not None
    assert printed["batch"]["converged"] == 3
    assert printed["baseline"]["same_plan"] is True
    for k in ("python", "jax", "jaxlib", "numpy", "pinocchio", "proxsuite", "cpu"):
        assert printed["machine"][k]

    def walk(x):
        if isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)
        elif isinstance(x, float):
            assert math.isfinite(x)

    walk(printed)


def test_out_is_never_overwritten(tmp_path, capsys, bench):
    out = tmp_path / "table.txt"
    out.write_text("keep me")
    assert bench.main([*TINY, "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.read_text() == "keep me"


def test_missing_sensitivity_study_prints_na_not_a_number(bench):
    r = bench.run(bench.argparse.Namespace(
        plans=1, batch=3, baseline=1, seed=0, cold_repeats=1, cold_cache=False,
        sensitivity_wait=0.0, skip_cold=True, skip_sensitivity=True, skip_baseline=True,
        quick=False, json=False, out=None, force=False))
    r["sensitivity"], r["sensitivity_skipped"] = None, False
    line = next(ln for ln in bench.format_table(r).splitlines() if "sensitivity study" in ln)
    assert "n/a (not available)" in line


def test_bad_sizes_are_refused(bench, capsys):
    assert bench.main(["--plans", "0", "--skip-cold"]) == 2
    assert "--plans must be between 1 and 10000" in capsys.readouterr().err


def _options(bench, argv):
    parser = bench.argparse.ArgumentParser()
    bench.add_arguments(parser)
    options = parser.parse_args(argv)
    bench.check_options(options)
    return options


def test_quick_keeps_an_explicit_plans_and_sizes_are_range_checked(bench):
    assert _options(bench, ["--quick"]).plans == 3
    assert _options(bench, ["--quick", "--plans", "7"]).plans == 7
    assert _options(bench, []).plans == 25
    for argv, needle in ((["--plans", "0"], "--plans must be between 1 and 10000"),
                         (["--plans", "10001"], "--plans must be between 1 and 10000"),
                         (["--quick", "--plans", "-2"], "--plans must be between 1"),
                         (["--reference", "/nonexistent/python"], "not an executable")):
        with pytest.raises(ValueError, match=needle):
            _options(bench, argv)


def test_reference_is_run_with_the_same_sizes_and_shown_as_ratios(bench):
    options = _options(bench, ["--quick", "--plans", "5"])
    argv = bench.reference_argv(options)
    assert argv[:2] == ["--plans", "5"] and "--skip-cold" in argv and "--quick" not in argv
    this = {"warm_plan": {"wall_s": {"median": 0.004}}, "batch": {"wall_s": 0.5},
            "memory": {"benchmark_process_max_rss_mb": 500.0}, "cold_start": None}
    ref = {"warm_plan": {"wall_s": {"median": 0.008}}, "batch": {"wall_s": 0.25},
           "memory": {"benchmark_process_max_rss_mb": 1000.0}}
    ratios = {r["figure"]: r["ratio"] for r in bench.reference_ratios(this, ref)}
    assert ratios == {"warm full plan, median": 2.0, "batch of patients, warm": 0.5,
                      "peak memory of the benchmark process": 2.0}


def test_the_launcher_s_children_report_their_own_peak_memory(bench):
    """The reference benchmark is started by a launcher made while the benchmark is small:
    Linux keeps ru_maxrss across fork and exec, so a child of a grown process would report
    the parent's peak as its own; the launcher's child does not, and peak_rss_mb (VmHWM)
    is this process's own."""
    import os
    import sys

    launcher = bench.start_launcher()
    ballast = bytearray(400 * 1024 * 1024)
    for i in range(0, len(ballast), 4096):
        ballast[i] = 1
    probe = "import resource; print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)"
    code, out, _ = bench.run_launched(launcher, [sys.executable, "-c", probe], dict(os.environ),
                                      os.getcwd())
    assert code == 0 and int(out) < 300  # MB: its own, not this process's 400+
    assert bench.peak_rss_mb() >= 400
    del ballast
