"""Tabulate Millard 2012 force-length curves as OpenSim evaluates them for UPAT v4.

Writes ``pineye/data/force_length_millard2012_upat_dense.csv`` (the provenance of that file):
the active-force-length and fibre (passive) force-length curves of the bundled UPAT v4 model's
lateral rectus (its six muscles share the curve parameters), read from OpenSim
(``Millard2012EquilibriumMuscle.getActiveForceLengthCurve().calcValue`` and
``getFiberForceLengthCurve().calcValue``) every ``STEP`` l_opt: the active curve on
[0.55, 1.80] l_opt (zero outside), the passive curve on [0.82, 1.80] l_opt (zero below, and
pineye extends it linearly beyond its last knot, as Millard's curve is linear there).

Run: ``python -m pineye.interop.tabulate_curves [OUT.csv]`` (needs ``opensim``).
:func:`curve_errors` measures a curve set against OpenSim's curves on a fine grid.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

STEP = 0.005
ACTIVE_RANGE = (0.55, 1.80)
PASSIVE_RANGE = (0.82, 1.80)
DENSE_FILE = "force_length_millard2012_upat_dense.csv"


def opensim_curves():
    """(active, passive) callables of l (l_opt units): UPAT v4's LR curves in OpenSim."""
    import opensim as osim

    from .opensim import load_opensim_model, upat_v4_text

    model, _ = load_opensim_model(upat_v4_text())
    mu = osim.Millard2012EquilibriumMuscle.safeDownCast(model.getMuscles().get("r_Lateral_Rectus"))
    fa = mu.getActiveForceLengthCurve()
    fp = mu.getFiberForceLengthCurve()
    return (lambda l: float(fa.calcValue(float(l)))), (lambda l: float(fp.calcValue(float(l)))), \
        (model, fa, fp)


def _grid(lo, hi):
    n = int(round((hi - lo) / STEP))
    return np.round(lo + STEP * np.arange(n + 1), 6)


def tabulate(path: str | Path) -> None:
    import opensim as osim

    fa, fp, _keep = opensim_curves()
    la, lp = _grid(*ACTIVE_RANGE), _grid(*PASSIVE_RANGE)
    lines = [
        "# Normalised force-length knots of extraocular muscle, dense (every 0.005 l_opt).",
        "# Source: Millard 2012 curves (Millard M, Uchida T, Seth A, Delp SL 2013, J Biomech Eng",
        "# 135:021005) with the parameters of the UPAT oculomotor model v4 (Filip, Stanev,",
        "# Moustakas 2018, arXiv:1807.07332; mitkof6/upat_eye_model, CC BY 4.0): active 0.55 /",
        "# 0.70 / 1.80 l_opt, shallow ascending slope 2.4, minimum 0; passive strain at zero force",
        "# -0.18, at one normalised force 0.40 (OpenSim fills stiffness 2/0.58, low-force",
        "# stiffness 0.2, curviness 0.75).",
        f"# Tabulated by pineye.interop.tabulate_curves with OpenSim {osim.__version__}",
        "# (ActiveForceLengthCurve / FiberForceLengthCurve.calcValue of the bundled UPAT v4",
        "# model's r_Lateral_Rectus), values to 12 significant digits; the end values of the",
        "# active curve and the first passive value are set to exactly 0 (OpenSim: < 1e-12).",
        "# curve: active|passive; l: fibre length / optimal fibre length; f: force / F_max",
        "curve,l,f",
    ]
    for name, grid, f in (("active", la, fa), ("passive", lp, fp)):
        for k, l in enumerate(grid):
            v = f(l)
            if (name == "active" and k in (0, len(grid) - 1)) or (name == "passive" and k == 0):
                if abs(v) > 1e-9:
                    raise RuntimeError(f"{name} curve is {v} at its end l = {l}, not 0")
                v = 0.0
            lines.append(f"{name},{l:.3f},{v:.12g}")
    from ..outputs import write_text

    write_text(path, "\n".join(lines) + "\n", force=True)  # a maintainer's regeneration


def curve_errors(curves, lo=0.55, hi=1.8, n=2501) -> dict:
    """Largest |pineye - OpenSim| of the active and passive factors on a fine grid of l, and
    the largest relative error where the OpenSim value exceeds 0.01 (fractions)."""
    fa, fp, _keep = opensim_curves()
    grid = np.linspace(lo, hi, n)
    out = {}
    for name, ref, mine in (("active", fa, curves.active), ("passive", fp, curves.passive)):
        r = np.array([ref(l) for l in grid])
        m = np.asarray(mine(grid))
        big = r > 0.01
        out[name] = {"max_abs": float(np.max(np.abs(m - r))),
                     "max_rel_above_0.01": float(np.max(np.abs(m - r)[big] / r[big]))}
    return out


if __name__ == "__main__":
    default = Path(__file__).resolve().parents[1] / "data" / DENSE_FILE
    tabulate(sys.argv[1] if len(sys.argv) > 1 else default)
