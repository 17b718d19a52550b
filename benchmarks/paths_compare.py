"""Straight vs wrapped muscle paths on the emmetropic eye: the numbers behind the default.

Run: ``python benchmarks/paths_compare.py [--tone T] [--calibrate FILE]``. Printed, never
asserted. For each path choice (LTI law, comitant pathology, the shipped planning tone unless
``--tone``): the arcs of contact in primary gaze (``pineye describe``), the ``pineye validate``
dose table, ``pineye ninegaze --deviation 25 --exo`` (pre-op and after the planned unilateral
LR recession) and the 25 PD plan. ``--calibrate FILE`` then fits the planning tone on wrapped
paths exactly as ``pineye calibrate`` does (one global parameter, the emmetropic unilateral LR
intervals at 15-25 PD) and writes it to FILE.
"""

from __future__ import annotations

import argparse
import time

from pineye.cli.clinical import format_nine_gaze
from pineye.cli.common import format_plan
from pineye.cli.studies import format_validation
from pineye.clinical.describe import arcs_of_contact_mm
from pineye.clinical.ninegaze import nine_gaze
from pineye.studies.validation import validate
from pineye.surgery.arguments import resolve_patient
from pineye.surgery.planning import plan


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tone", type=float, default=None)
    ap.add_argument("--calibrate", metavar="FILE", default=None)
    ap.add_argument("--paths", nargs="+", default=["straight", "wrapped"])
    args = ap.parse_args(argv)
    for paths in args.paths:
        t0 = time.perf_counter()
        pm = resolve_patient(None, paths=paths)
        print(f"==================== paths {paths} ====================")
        print("arcs of contact (primary gaze, wrapped geometry; pineye describe):",
              ", ".join(f"{m} {v:.2f} mm" for m, v in arcs_of_contact_mm(pm.patient).items()))
        print(format_validation(validate(patient=pm, tone=args.tone)))
        print(format_nine_gaze(nine_gaze(25.0, "exo", patient=pm, tone=args.tone)))
        print(format_plan(plan(25.0, "exo", patient=pm, tone=args.tone)))
        print(f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.calibrate:
        from pineye.studies.calibration import run_calibration

        result, files = run_calibration(patient=resolve_patient(None, paths="wrapped"),
                                        calibration_file=args.calibrate, force=True)
        print(f"calibrated tone on wrapped paths: {result.tone:.6g} (before {result.tone_before:g})"
              f"; r* {', '.join(f'{r:.3f}' for r in result.after.recessions_mm)} mm at "
              f"{', '.join(f'{p:g}' for p in result.pds)} PD; files {files}")


if __name__ == "__main__":
    main()
