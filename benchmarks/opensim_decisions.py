"""The three decisions of issue 12, measured: insertion projection, force-length table,
tissue law. Printed, never asserted. Run: ``python benchmarks/opensim_decisions.py``.

Every variant changes one thing against pineye's shipped defaults (emmetropic eye, active
pulleys, calibrated tone, projected insertions, sparse table, tissue law on log R) and reports
the planned LR recession r* (mm) for 15 / 20 / 25 PD exotropia. The tissue-law variant swaps
``pineye.model.plant.orbital_torque`` for UPAT's per-coordinate law in a fresh process (the planning
steps are jitted on first use).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from importlib import resources

import numpy as np

PDS = (15.0, 20.0, 25.0)


def recessions(variant: str) -> dict:
    from pineye.model.muscle import load_curves
    from pineye.model.patient import load_patient
    from pineye.surgery.planning import plan

    if variant == "fick_tissue":
        import pineye.model.plant as plant
        from pineye.interop.conventions import fick_orbital_torque

        plant.orbital_torque = lambda R, p: fick_orbital_torque(R, p.orbital_k_linear,
                                                                p.orbital_k_cubic)
    curves = None
    if variant == "dense_table":
        from pineye.interop.tabulate_curves import DENSE_FILE

        curves = load_curves(resources.files("pineye.data").joinpath(DENSE_FILE))
    pm = load_patient(curves=curves)
    if variant == "source_insertions":
        from pineye.interop.opensim import import_osim, upat_v4_text
        from pineye.model.patient import parse_patient_xml

        src = parse_patient_xml(import_osim(upat_v4_text()))
        ins = np.array([m.insertion for m in src.muscles])
        pm = dataclasses.replace(pm, patient=pm.patient.replace(insertion=ins))
    if variant == "upat_projected":  # the same geometry, projected (what the loader does)
        from pineye.interop.opensim import import_osim, upat_v4_text
        from pineye.model.patient import load_patient_text

        up = load_patient_text(import_osim(upat_v4_text(), active_pulleys=True,
                                            project_insertions=True))
        pm = dataclasses.replace(pm, patient=pm.patient.replace(insertion=up.patient.insertion))
    return {str(pd): plan(pd, "exo", patient=pm).recession_mm for pd in PDS}


def plant_differences():
    """Insertion projection and table against OpenSim-exact curves: passive force, moment
    arm about the main axis, penetration of the straight tendon into the globe, primary gaze."""
    import jax.numpy as jnp

    from pineye.interop.opensim import import_osim, upat_v4_text
    from pineye.interop.tabulate_curves import curve_errors
    from pineye.model.muscle import load_curves
    from pineye.model.patient import MUSCLES, load_patient_text, parse_patient_xml
    from pineye.model.plant import muscle_state

    pm = load_patient_text(import_osim(upat_v4_text()), pulleys="fixed")
    src = np.array([m.insertion for m in parse_patient_xml(import_osim(upat_v4_text())).muscles])
    a = jnp.zeros(6)
    proj = muscle_state(jnp.eye(3), a, pm.patient)
    raw = muscle_state(jnp.eye(3), a, pm.patient.replace(insertion=jnp.asarray(src)))
    main = {"LR": 1, "MR": 1, "SR": 2, "IR": 2, "SO": 0, "IO": 0}
    out = {}
    for i, m in enumerate(MUSCLES):
        k = main[m]

        def depth(ins, pulley):
            # deepest point of the straight insertion->pulley segment inside the 12 mm sphere
            t = np.clip(-np.dot(ins, pulley - ins) / np.dot(pulley - ins, pulley - ins), 0, 1)
            return 12e-3 - np.linalg.norm(ins + t * (pulley - ins))

        out[m] = {
            "radial_offset_mm": float(np.linalg.norm(src[i]) * 1e3 - 12.0),
            "passive_change_pct": float(100 * (raw.passive_factor[i] / proj.passive_factor[i] - 1)),
            "main_arm_mm_projected": float(abs(proj.moment_arm[i, k]) * 1e3),
            "main_arm_mm_source": float(abs(raw.moment_arm[i, k]) * 1e3),
            "tendon_inside_globe_mm_projected": float(depth(np.asarray(pm.patient.insertion[i]),
                                                            np.asarray(pm.patient.pulley[i])) * 1e3),
            "tendon_inside_globe_mm_source": float(depth(src[i], np.asarray(pm.patient.pulley[i])) * 1e3),
        }
    errs = {"sparse": curve_errors(load_curves(), 0.75, 1.2, 901)}
    from pineye.interop.tabulate_curves import DENSE_FILE
    errs["dense"] = curve_errors(load_curves(resources.files("pineye.data").joinpath(DENSE_FILE)),
                                 0.55, 1.8, 2501)
    return out, errs


def main():
    if len(sys.argv) > 2 and sys.argv[1] == "--variant":
        print(json.dumps(recessions(sys.argv[2])))
        return
    table = {}
    for v in ("shipped", "dense_table", "fick_tissue", "source_insertions", "upat_projected"):
        res = subprocess.run([sys.executable, __file__, "--variant", v], capture_output=True,
                             text=True, check=True)
        table[v] = json.loads(res.stdout.strip().splitlines()[-1])
    print("planned LR recession r* (mm), emmetropic eye, pineye defaults except the variant")
    print(f"{'variant':<20}" + "".join(f"{pd:>10.0f} PD" for pd in PDS) + "   change vs shipped (mm)")
    for v, r in table.items():
        d = [r[str(pd)] - table["shipped"][str(pd)] for pd in PDS]
        print(f"{v:<20}" + "".join(f"{r[str(pd)]:>13.3f}" for pd in PDS)
              + "   " + " ".join(f"{x:+.3f}" for x in d))
    per_muscle, errs = plant_differences()
    print("\ninsertions: UPAT v4 source (0.0-1.0 mm off the sphere) vs projected, primary gaze")
    for m, row in per_muscle.items():
        print(f"  {m}: " + ", ".join(f"{k} {v:+.3f}" for k, v in row.items()))
    print("\nforce-length tables vs OpenSim's Millard 2012 (sparse on 0.75-1.2 l_opt, dense on "
          "0.55-1.8):", json.dumps(errs))


if __name__ == "__main__":
    main()
