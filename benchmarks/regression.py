"""The model's numbers, before and after: a regression table against a stored baseline.

Speed work must not move a number. This script computes, through the public API and the
command line (the JSON a user sees), the cases below and compares each number with the
baseline ``benchmarks/regression_baseline.json``:

- ``plans``: the six default plans (``pineye plan ... --json``): exotropia 15 and 25 PD
  (unilateral LR recession), exotropia 35 PD bilateral LR recession, exotropia 25 PD
  recess-resect, esotropia 15 and 25 PD (unilateral MR recession);
- ``ninegaze``: the nine-gaze rows of 25 PD exotropia (``pineye ninegaze --deviation 25 --exo
  --json``);
- ``validation``: the 15, 20 and 25 PD rows of the validation against the clinical intervals
  (:func:`pineye.studies.validation.validate`, no fine curves) and its mean errors;
- ``myopia``: the rows of the myopia study (:func:`pineye.studies.myopia.run_myopia_study`,
  the four shipped eyes), and its large-angle rows.

Tolerances (absolute) by the unit in the name of the number: ``*_mm`` 1e-6 mm; ``*_pd`` 1e-4 PD;
``*_deg`` 1e-4 deg; activations and other dimensionless numbers 1e-6 (relative to
max(1, |baseline|)). Strings (muscles, actions, statuses, advice) must be equal. Wall times,
iteration counts and solver residuals (torques in N m, KKT residuals) are not compared: they
measure the solver, not the model.

    python benchmarks/regression.py                  # the table, exit 1 on any difference
    python benchmarks/regression.py --only plans,ninegaze
    python benchmarks/regression.py --write-baseline # after a deliberate model change
    python benchmarks/regression.py --json           # the computed numbers

``--write-baseline`` replaces the stored baseline with what the code computes now: run it when
the model is changed on purpose, and say so in the commit.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import os
import sys
import time
from pathlib import Path

BASELINE = Path(__file__).resolve().parent / "regression_baseline.json"
SECTIONS = ("plans", "ninegaze", "validation", "myopia")
CHEAP = ("plans", "ninegaze")  # what tests/test_regression.py checks

#: name -> the ``pineye`` command line whose JSON is recorded
PLANS = {
    "exo_15_unilateral_LR": "plan --deviation 15 --exo",
    "exo_25_unilateral_LR": "plan --deviation 25 --exo",
    "exo_35_bilateral_LR": "plan --deviation 35 --exo --procedure bilateral",
    "exo_25_recess_resect": "plan --deviation 25 --exo --procedure recess-resect",
    "eso_15_unilateral_MR": "plan --deviation 15 --eso",
    "eso_25_unilateral_MR": "plan --deviation 25 --eso",
}
NINEGAZE = {"exo_25_ninegaze": "ninegaze --deviation 25 --exo"}
VALIDATION_PDS = (15.0, 20.0, 25.0)

TOLERANCE = {"mm": 1e-6, "pd": 1e-4, "deg": 1e-4, "other": 1e-6}
#: keys whose values measure the solver (time, work, residual torque), not the model
SKIP_KEYS = {"wall_time_s", "steps", "iterations", "activation_residual_torque_nm",
             "activation_kkt_residual", "qp_iterations", "first_call_s"}
#: keys holding file paths (the baseline may come from another checkout): compared by name
PATH_KEYS = {"patient", "fellow_patient", "path", "table"}


# ----------------------------------------------------------------------------- computing


def _cli_json(command: str) -> dict:
    """The JSON ``pineye <command> --json`` prints (run in this process)."""
    from pineye.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(command.split() + ["--json"])
    if status != 0:
        raise RuntimeError(f"pineye {command} --json exited with {status}")
    return json.loads(out.getvalue())


def _plain(value):
    """Dataclasses and tuples as JSON-able dicts and lists."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy / jax scalars
        return value.item()
    return value


def compute_plans() -> dict:
    return {name: _cli_json(cmd) for name, cmd in PLANS.items()}


def compute_ninegaze() -> dict:
    return {name: _cli_json(cmd) for name, cmd in NINEGAZE.items()}


def compute_validation() -> dict:
    from pineye.studies.validation import validate

    result = validate(curve_pds={})
    rows = [_plain(r) for r in result.rows if r.pd_clinical in VALIDATION_PDS]
    return {"rows": rows, "summary": _plain(result.summary), "tone": result.tone}


def compute_myopia() -> dict:
    from pineye.studies.myopia import run_myopia_study

    result = run_myopia_study()
    return {"rows": _plain(result.rows), "large_angle": _plain(result.large_angle),
            "tone": result.tone}


COMPUTE = {"plans": compute_plans, "ninegaze": compute_ninegaze,
           "validation": compute_validation, "myopia": compute_myopia}


def compute(sections=SECTIONS) -> tuple[dict, dict]:
    """({section: numbers}, {section: wall time s}) computed by the code imported now."""
    os.environ.setdefault("PINEYE_NO_COMPILE_CACHE", "1")  # no writes to the user's cache
    out, times = {}, {}
    for s in sections:
        t = time.perf_counter()
        out[s] = COMPUTE[s]()
        times[s] = time.perf_counter() - t
    return out, times


# ----------------------------------------------------------------------------- comparing


def flatten(tree, prefix: str = "") -> dict:
    """{dotted.path: leaf} of a JSON tree, without the keys in SKIP_KEYS."""
    out = {}
    if isinstance(tree, dict):
        for k, v in tree.items():
            if k in SKIP_KEYS:
                continue
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix] = tree
    return out


def unit_of(path: str) -> str:
    """'mm', 'pd', 'deg' or 'other': the unit named by the innermost key that names one."""
    keys = [k.split("[")[0].lower() for k in path.split(".")]
    for key in reversed(keys):
        for unit in ("mm", "pd", "deg"):
            if key.endswith("_" + unit) or key == unit or f"_{unit}_" in key:
                return unit
    return "other"


def _leaf_key(path: str) -> str:
    return path.split(".")[-1].split("[")[0]


def compare(baseline: dict, current: dict) -> list[dict]:
    """One row per compared number or string: path, unit, baseline, current, |difference|,
    tolerance, ok."""
    base, cur = flatten(baseline), flatten(current)
    rows = []
    for path in sorted(set(base) | set(cur)):
        b, c = base.get(path, "<missing>"), cur.get(path, "<missing>")
        unit = unit_of(path)
        tol = TOLERANCE[unit]
        if _leaf_key(path) in PATH_KEYS and isinstance(b, str) and isinstance(c, str):
            b, c = Path(b).name, Path(c).name
        num = (isinstance(b, (int, float)) and isinstance(c, (int, float))
               and not isinstance(b, bool) and not isinstance(c, bool))
        if num:
            diff = abs(float(c) - float(b))
            scale = max(1.0, abs(float(b))) if unit == "other" else 1.0
            ok = (math.isfinite(diff) and diff <= tol * scale) or b == c
        else:
            diff, ok = None, b == c
        rows.append({"path": path, "unit": unit, "baseline": b, "current": c,
                     "difference": diff, "tolerance": tol, "ok": bool(ok)})
    return rows


def summary_table(baseline: dict, current: dict, times: dict) -> tuple[str, bool]:
    """The before/after table (one line per section and unit: how many numbers, the largest
    difference, the tolerance) and the differing entries; and whether all agree."""
    lines = [f"{'section':<11} {'unit':<6} {'compared':>8} {'max |after - before|':>21} "
             f"{'tolerance':>9}  ok   time"]
    all_ok = True
    bad_rows = []
    for section in current:
        if section not in baseline:
            lines.append(f"{section:<11} (no baseline: run --write-baseline)")
            all_ok = False
            continue
        rows = compare(baseline[section], current[section])
        bad_rows += [(section, r) for r in rows if not r["ok"]]
        units = sorted({r["unit"] for r in rows} | {"text"})
        for unit in units:
            sel = [r for r in rows if (r["unit"] == unit and r["difference"] is not None)
                   or (unit == "text" and r["difference"] is None)]
            if not sel:
                continue
            ok = all(r["ok"] for r in sel)
            all_ok &= ok
            if unit == "text":
                worst, tol = f"{sum(not r['ok'] for r in sel)} differ", "equal"
            else:
                worst = f"{max(r['difference'] for r in sel):.3e}"
                tol = f"{TOLERANCE[unit]:.0e}"
            lines.append(f"{section:<11} {unit:<6} {len(sel):>8} {worst:>21} {tol:>9}  "
                         f"{'yes' if ok else 'NO':<4} {times.get(section, 0.0):5.1f} s")
    for section, r in bad_rows[:40]:
        lines.append(f"  DIFFERS {section}: {r['path']} ({r['unit']}): {r['baseline']!r} -> "
                     f"{r['current']!r}")
    if len(bad_rows) > 40:
        lines.append(f"  ... and {len(bad_rows) - 40} more")
    return "\n".join(lines), all_ok


def load_baseline(path: Path = BASELINE) -> dict:
    data = json.loads(Path(path).read_text())
    return data["sections"]


# ----------------------------------------------------------------------------- command line


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma-separated sections (default all: {','.join(SECTIONS)})")
    parser.add_argument("--baseline", type=Path, default=BASELINE, help="baseline JSON file")
    parser.add_argument("--write-baseline", action="store_true",
                        help="replace the baseline with what the code computes now")
    parser.add_argument("--json", action="store_true", help="print the computed numbers")
    args = parser.parse_args(argv)
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        parser.error(f"unknown section(s) {', '.join(unknown)}; choose from {', '.join(SECTIONS)}")
    current, times = compute(sections)
    if args.write_baseline:
        import subprocess

        import pineye

        old = load_baseline(args.baseline) if args.baseline.exists() else {}
        old.update(current)
        try:
            commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                    text=True, cwd=Path(pineye.__file__).parent).stdout.strip()
        except OSError:
            commit = ""
        args.baseline.write_text(json.dumps(
            {"about": "pineye's model numbers; written by benchmarks/regression.py "
                      "--write-baseline", "commit": commit, "sections": old},
            indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.baseline} (sections {', '.join(sections)}; commit {commit})")
        return 0
    if args.json:
        print(json.dumps(current, indent=1))
        return 0
    table, ok = summary_table(load_baseline(args.baseline), current, times)
    print(f"pineye regression against {args.baseline.name}")
    print(table)
    print("all numbers agree" if ok else "NUMBERS DIFFER")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
