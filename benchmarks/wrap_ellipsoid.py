"""The wrapped path on the myopic ellipsoid against an independent numerical geodesic.

Run: ``python benchmarks/wrap_ellipsoid.py [patient.urdf ...]`` (default: the shipped -9 D
eye). Printed, never asserted; tests/test_paths.py asserts bounds. For each muscle at primary
gaze, +-25 deg horizontal and vertical and the corners of the +-35 deg field (Fick, active
pulleys as the plant has them): the path length pulley -> insertion and the moment arm of
pineye's path (:func:`pineye.model.wrapping.ellipsoid_path`, a geodesic by collocation) and
of the shortest wrapped path by geodesic shooting
(:func:`pineye.interop.geodesic.numerical_path`, scipy).
"""

from __future__ import annotations

import math
import sys

import jax.numpy as jnp
import numpy as np

from pineye.interop.geodesic import numerical_path
from pineye.model.patient import MUSCLES, SHIPPED_PATIENTS_DIR, load_patient
from pineye.model.pulley import pulley_positions
from pineye.model.rotations import rotation_from_fick
from pineye.model.wrapping import ellipsoid_path

GAZES = {"primary": (0, 0), "h +25": (25, 0), "h -25": (-25, 0), "v +25": (0, 25),
         "v -25": (0, -25), "+35 +35": (35, 35), "+35 -35": (35, -35), "-35 +35": (-35, 35),
         "-35 -35": (-35, -35)}


def compare(patient):
    """Rows (gaze, muscle, arc mm, pineye L mm, geodesic L mm, dL um, |d arm| um, rel)."""
    rows = []
    for label, (h, v) in GAZES.items():
        R = rotation_from_fick(math.radians(h), math.radians(v))
        pulley_g = pulley_positions(R, patient) @ R  # in the globe frame
        for i, m in enumerate(MUSCLES):
            s = ellipsoid_path(pulley_g[i], patient.insertion[i], patient.globe_centre,
                             patient.semi_axes)
            g = numerical_path(pulley_g[i], patient.insertion[i], patient.globe_centre,
                               patient.semi_axes)
            d_arm = float(np.linalg.norm(np.asarray(s.moment_arm) - g.moment_arm))
            rows.append((label, m, float(s.arc_of_contact) * 1e3, float(s.length) * 1e3,
                         g.length * 1e3, (float(s.length) - g.length) * 1e6, d_arm * 1e6,
                         d_arm / float(np.linalg.norm(g.moment_arm))))
    return rows


def main(argv=None):
    files = (argv if argv else sys.argv[1:]) or [SHIPPED_PATIENTS_DIR / "myopic_-9D.urdf"]
    for f in files:
        pm = load_patient(f)
        print(f"{pm.name}: semi-axes {', '.join(f'{a * 1e3:.3f}' for a in pm.patient.semi_axes)}"
              " mm; pineye's wrapped path vs geodesic shooting")
        print(f"{'gaze':<8}{'muscle':<7}{'arc mm':>8}{'L pineye mm':>12}{'L geod mm':>11}"
              f"{'dL um':>10}{'|d arm| um':>12}{'rel arm':>10}")
        rows = compare(pm.patient)
        for r in rows:
            print(f"{r[0]:<8}{r[1]:<7}{r[2]:8.3f}{r[3]:12.5f}{r[4]:11.5f}{r[5]:10.2e}{r[6]:12.2e}"
                  f"{r[7]:10.2e}")
        print(f"  max |dL| {max(abs(r[5]) for r in rows):.2e} um; max |d arm| "
              f"{max(r[6] for r in rows):.2e} um (relative {max(r[7] for r in rows):.2e})")


if __name__ == "__main__":
    main()
