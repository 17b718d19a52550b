"""Run the fuzz suite (tests/test_fuzz.py) at a budget and print its table of outcomes.

    python benchmarks/fuzz_report.py                 # the full run: 10,000 inputs
    python benchmarks/fuzz_report.py --subset        # the default suite's subset
    python benchmarks/fuzz_report.py -k test_mutated_patient_files  # one test's surfaces
    python benchmarks/fuzz_report.py --timeout 900 --json fuzz.json
    python benchmarks/fuzz_report.py --merge a.json b.json   # one table of partitions' counts

Partitions (``-k`` selections that share no test, run side by side, each with ``--json``)
add up to the full run: ``--merge`` sums their counts per surface.

The table has one row per surface (a public function, a command, the input or output rule
of a reader or writer, an invariant): inputs, OK, clear error, and each fault class (foreign
exception, NaN, hang, silent wrong, wrong error, file outside/overwritten). A fault fails its
test (the suite has no mode that counts faults instead of failing), so a failing run's table
stops at the first fault of that test; the exit status is pytest's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ("inputs", "ok", "clear error", "foreign exception", "NaN", "hang", "silent wrong",
           "wrong error", "file outside/overwritten")
HEADERS = ("inputs", "OK", "clear error", "foreign exc.", "NaN", "hang", "silent wrong",
           "wrong error", "file outside/overwr.")


def format_table(surfaces: dict) -> str:
    width = max([len("surface"), len("total")] + [len(s) for s in surfaces])
    widths = [max(len(h), 6) for h in HEADERS]
    lines = ["  ".join(["surface".ljust(width)] + [h.rjust(w) for h, w in zip(HEADERS, widths)])]
    lines.append("-" * len(lines[0]))
    total = dict.fromkeys(COLUMNS, 0)
    for name in sorted(surfaces):
        row = surfaces[name]
        for c in COLUMNS:
            total[c] += row.get(c, 0)
        lines.append("  ".join([name.ljust(width)] + [str(row.get(c, 0)).rjust(w)
                                                      for c, w in zip(COLUMNS, widths)]))
    lines.append("-" * len(lines[0]))
    lines.append("  ".join(["total".ljust(width)] + [str(total[c]).rjust(w)
                                                     for c, w in zip(COLUMNS, widths)]))
    return "\n".join(lines)


def merged(tallies: list[dict]) -> dict:
    """The per-surface sums of several runs' counts (partitions that share no test)."""
    surfaces: dict = {}
    for data in tallies:
        for name, row in data["surfaces"].items():
            into = surfaces.setdefault(name, {})
            for column, count in row.items():
                into[column] = into.get(column, 0) + count
    return surfaces


def print_merged(files: list[Path]) -> int:
    tallies = []
    for f in files:
        try:
            tallies.append(json.loads(f.read_text()))
        except (OSError, ValueError) as exc:
            print(f"fuzz_report: cannot read {f}: {exc}", file=sys.stderr)
            return 2
    budgets = sorted({t["budget"] for t in tallies})
    print(f"\nfuzz suite, {len(files)} partitions merged (budget {budgets} inputs; "
          f"{sum(t.get('elapsed_s', 0) for t in tallies):.0f} s of runs):\n")
    print(format_table(merged(tallies)))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--examples", type=int, default=None,
                        help="inputs in all (default: the full run's 10,000)")
    parser.add_argument("--timeout", type=float, default=None,
                        help="per-call timeout, s (default: the suite's 600 s, which a first "
                             "compile on a loaded machine stays under)")
    parser.add_argument("--json", type=Path, help="also write the counts here")
    parser.add_argument("-k", dest="select", help="pytest -k expression (a subset of tests)")
    parser.add_argument("--subset", action="store_true",
                        help="the default suite's fast subset instead of the full run")
    parser.add_argument("--merge", type=Path, nargs="+", metavar="JSON",
                        help="print one table of the counts that partitions saved with --json "
                             "(runs nothing)")
    args = parser.parse_args(argv)
    if args.merge:
        return print_merged(args.merge)
    if args.examples is not None and not 1 <= args.examples <= 10_000_000:
        parser.error("--examples must be between 1 and 10,000,000")
    if args.timeout is not None and not 1.0 <= args.timeout <= 86_400.0:
        parser.error("--timeout must be between 1 and 86,400 s")
    with tempfile.TemporaryDirectory() as d:
        tally = Path(d) / "tally.json"
        env = dict(os.environ, PINEYE_FUZZ_TALLY=str(tally),
                   PINEYE_FUZZ_FULL="0" if args.subset else "1")
        if args.timeout is not None:
            env["PINEYE_FUZZ_TIMEOUT"] = str(args.timeout)
        if args.examples is not None:
            env["PINEYE_FUZZ_EXAMPLES"] = str(args.examples)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                   str(ROOT / "tests" / "test_fuzz.py")]
        if args.select:
            command += ["-k", args.select]
        t0 = time.perf_counter()
        proc = subprocess.run(command, env=env, cwd=ROOT)
        elapsed = time.perf_counter() - t0
        if not tally.exists():
            print("fuzz_report: the suite wrote no counts", file=sys.stderr)
            return 2
        data = json.loads(tally.read_text())
    print(f"\nfuzz suite, budget {data['budget']} inputs, {elapsed:.0f} s "
          f"(pytest exit status {proc.returncode}; load average "
          f"{os.getloadavg()[0]:.1f}):\n")
    print(format_table(data["surfaces"]))
    if args.json:
        from pineye.outputs import write_text

        data.update(elapsed_s=round(elapsed, 1), pytest_exit_status=proc.returncode,
                    select=args.select)
        write_text(args.json, json.dumps(data, indent=2) + "\n", force=True)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
