"""OpenSim oracle: the agreement table (emmetropic and -9 D) and a replayed 25 PD plan.

Run: ``python benchmarks/opensim_oracle.py`` (needs ``opensim``). Printed, never asserted
here; tests/test_opensim_oracle.py asserts the targets.

Both engines: fixed pulleys, straight paths, the patient's (projected) insertions, Millard
2012 curves (OpenSim exactly; pineye through the dense table
data/force_length_millard2012_upat_dense.csv), activations = pineye's a_healthy.
"""

from __future__ import annotations

import math

import numpy as np

from pineye.interop.opensim import export_osim
from pineye.interop.oracle import OpenSimEye, agreement, format_agreement
from pineye.model.muscle import load_curves
from pineye.model.patient import MUSCLES, SHIPPED_PATIENTS_DIR, load_patient
from pineye.surgery.planning import plan
from pineye.surgery.stepwise import healthy_activations
from pineye.surgery.pathology import with_force_ratio
from pineye.surgery.recession import recessed
from pineye.interop.tabulate_curves import DENSE_FILE

PATIENTS = {"emmetropic": "emmetropic.urdf", "-9 D": "myopic_-9D.urdf"}


def dense_patient(file):
    from importlib import resources

    curves = load_curves(resources.files("pineye.data").joinpath(DENSE_FILE))
    # OpenSim's Millard2012 muscle is the Hill law: compare like with like (the tests do too)
    return load_patient(SHIPPED_PATIENTS_DIR / file, pulleys="fixed", curves=curves,
                        force_law="hill")


def replay(pm, deviation_pd=25.0):
    """A 25 PD LR plan in pineye, replayed in OpenSim before and after surgery (PD)."""
    p = plan(deviation_pd, "exo", patient=pm, pulleys="fixed", pathology="overacting")
    a = np.array([p.healthy_activations[m] for m in MUSCLES])
    mask = np.eye(6)[MUSCLES.index("LR")]
    sick = with_force_ratio(pm.patient, mask, p.force_ratio)
    out = {"plan": p}
    for label, r_mm in (("before", 0.0), ("after r*", p.recession_mm),
                        ("after rounded", p.rounded_recession_mm)):
        eye = OpenSimEye(export_osim(recessed(sick, mask, r_mm * 1e-3), activations=a))
        q = eye.equilibrium(a).value
        out[label] = 100 * math.tan(-q[0])  # right eye: abduction = -q1
    return out


def main():
    for label, file in PATIENTS.items():
        pm = dense_patient(file)
        a = np.asarray(healthy_activations(pm).activations)
        eye = OpenSimEye(export_osim(pm, activations=a))
        print(format_agreement(f"\n{label} ({file}), fixed pulleys, dense curves", agreement(pm, eye, a)))
        r = replay(pm)
        p = r["plan"]
        print(f"25 PD exo plan, LR: F_max x{p.force_ratio:.4f} ({p.fitted_f_max_n:.4f} N), "
              f"r* = {p.recession_mm:.3f} mm (rounded {p.rounded_recession_mm:.1f} mm)")
        print(f"  pineye predicts: before +{p.deviation_pd:.3f} PD, after r* "
              f"{p.residual.horizontal_pd:+.4f} PD, after rounded {p.rounded_residual.horizontal_pd:+.4f} PD")
        print(f"  OpenSim replays: before {r['before']:+.4f} PD, after r* {r['after r*']:+.4f} PD, "
              f"after rounded {r['after rounded']:+.4f} PD")


if __name__ == "__main__":
    main()
