r"""Plant checks against published mechanics (issue 13), for either force law.

* **Passive horizontal stiffness near primary gaze** (Simonsz et al. 1986, awake volunteers:
  0.52-1.26 g/deg): the horizontal torque needed to hold the eye at +-``step_deg`` of
  abduction with the primary-gaze command held fixed, divided by the rotation and by the
  globe radius, in grams-force per degree (the clinical unit: force at the globe surface).
* **Forced duction of the relaxed eye** (Kang et al. 2020, under general anaesthesia, 10 mm
  = 50 deg: medial 49.0, lateral 44.8 g): the torque holding the eye at 50 deg of
  abduction / adduction with every activation zero, over the globe radius, in grams-force.
* **Fixation tensions over the field** (Collins 1975/1981: 8-12 g about 15 deg out of a
  muscle's field, ~40 g in field, LR 59 g / MR 75 g at 50 deg in field): the LR and MR
  tensions of the healthy eye holding each gaze with the planning QP.

The numbers are reported, not tuned: the LTI law's slope comes from Simonsz's stiffness
(pineye/data/force_law_lti.json), so the stiffness check is a consistency check for that
law and an independent one for the Hill law.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..model.plant import muscle_state, net_torque
from ..records import to_json_text
from ..solvers.activation import activations_holding_gaze
from ..solvers.versions import gaze_axis, listing_rotation
from . import add_model_arguments

G = 9.80665e-3  # N per gram-force
SIMONSZ_STIFFNESS_G_PER_DEG = (0.52, 1.26)
KANG_FORCED_DUCTION_G = (44.8, 49.0)  # lateral, medial at 50 deg

_torque = jax.jit(net_torque)
_state = jax.jit(muscle_state)


def _radius(patient) -> float:
    return float(np.mean(np.asarray(patient.semi_axes)))


def horizontal_torque_nm(patient, abduction_deg: float, activations) -> float:
    """Abducting component of the net torque (N·m) at a Listing gaze of that abduction."""
    R = jnp.asarray(listing_rotation(math.radians(abduction_deg), 0.0, float(patient.side)))
    tau = _torque(R, jnp.asarray(activations), patient)
    return float(tau @ gaze_axis("horizontal", float(patient.side)))


def passive_stiffness_g_per_deg(patient, activations, step_deg: float = 2.0) -> float:
    """Restoring stiffness near primary gaze, command fixed (g/deg at the globe surface)."""
    t_plus = horizontal_torque_nm(patient, step_deg, activations)
    t_minus = horizontal_torque_nm(patient, -step_deg, activations)
    k = -(t_plus - t_minus) / (2 * step_deg)  # N·m per deg
    return k / _radius(patient) / G


def forced_duction_g(patient, duction_deg: float = 50.0) -> dict:
    """Force (g at the globe surface) holding the relaxed eye (a = 0) at +-duction_deg."""
    zero = np.zeros(6)
    out = {}
    for name, sign in (("abduction", 1.0), ("adduction", -1.0)):
        tau = horizontal_torque_nm(patient, sign * duction_deg, zero)
        out[name] = abs(tau) / _radius(patient) / G
    return out


def fixation_tensions_g(patient, abductions_deg, *, tone: float, alpha: float = 1e-3) -> list:
    """LR and MR tension (g) and activations holding each abduction (planning QP)."""
    rows = []
    for th in abductions_deg:
        R = jnp.asarray(listing_rotation(math.radians(th), 0.0, float(patient.side)))
        a = activations_holding_gaze(R, patient, tone=tone, alpha=alpha).activations
        s = _state(R, jnp.asarray(a), patient)
        rows.append({"abduction_deg": float(th), "LR_g": float(s.tension[0]) / G,
                     "MR_g": float(s.tension[1]) / G, "LR_a": float(a[0]), "MR_a": float(a[1])})
    return rows


# Collins' bands (g): the minimum about 15 deg out of a muscle's field (Collins 1975), and the
# tension at 45-50 deg in field (about 40 g, Collins 1975; LR 59 / MR 75 g at 50 deg, 1981).
COLLINS_OUT_OF_FIELD_G = (8.0, 12.0)
COLLINS_IN_FIELD_G = (40.0, 75.0)
TABLE_ABDUCTIONS_DEG = (-50, -40, -30, -25, -20, -15, -10, -5, 0, 5, 10, 15, 20, 25, 30, 40, 50)


def collins_checks(patient, *, tone: float, alpha: float = 1e-3) -> dict:
    """The horizontal recti's fixation tensions (g) where Collins measured them: 15 deg out of
    each muscle's field (LR at 15 deg adduction, MR at 15 deg abduction) and 50 deg in it."""
    rows = {r["abduction_deg"]: r for r in
            fixation_tensions_g(patient, (-50.0, -15.0, 15.0, 50.0), tone=tone, alpha=alpha)}
    return {"LR_out_15_g": rows[-15.0]["LR_g"], "MR_out_15_g": rows[15.0]["MR_g"],
            "LR_in_50_g": rows[50.0]["LR_g"], "MR_in_50_g": rows[-50.0]["MR_g"]}


def plant_checks(patient, *, tone: float, alpha: float = 1e-3,
                 abductions_deg=TABLE_ABDUCTIONS_DEG) -> dict:
    """Every check of this module for one patient (its force law, activation objective and
    muscle paths)."""
    R0 = jnp.eye(3)
    a0 = activations_holding_gaze(R0, patient, tone=tone, alpha=alpha).activations
    return {
        "force_law": patient.law.name,
        "objective": patient.objective.name,
        "paths": patient.paths,
        "tone": float(tone),
        "stiffness_g_per_deg": passive_stiffness_g_per_deg(patient, a0),
        "stiffness_relaxed_g_per_deg": passive_stiffness_g_per_deg(patient, np.zeros(6)),
        "forced_duction_g": forced_duction_g(patient),
        "collins": collins_checks(patient, tone=tone, alpha=alpha),
        "field": fixation_tensions_g(patient, abductions_deg, tone=tone, alpha=alpha),
    }


def format_plant_checks(r: dict) -> str:
    lo, hi = SIMONSZ_STIFFNESS_G_PER_DEG
    c, d = r["collins"], r["forced_duction_g"]
    out_lo, out_hi = COLLINS_OUT_OF_FIELD_G
    in_lo, in_hi = COLLINS_IN_FIELD_G
    lines = [
        f"pineye study plantchecks: force law {r['force_law']}, activation objective "
        f"{r['objective']}, muscle paths {r['paths']}, tone {r['tone']:.6g}",
        f"  horizontal stiffness near primary: {r['stiffness_g_per_deg']:.2f} g/deg (command "
        f"fixed), {r['stiffness_relaxed_g_per_deg']:.2f} relaxed; Simonsz 1986 {lo}-{hi}",
        f"  forced 50 deg duction, relaxed eye: abduction {d['abduction']:.1f} g, adduction "
        f"{d['adduction']:.1f} g; Kang 2020 lateral 44.8, medial 49.0",
        f"  15 deg out of field: LR {c['LR_out_15_g']:.1f} g, MR {c['MR_out_15_g']:.1f} g; "
        f"Collins 1975 {out_lo:g}-{out_hi:g}",
        f"  50 deg in field: LR {c['LR_in_50_g']:.1f} g, MR {c['MR_in_50_g']:.1f} g; Collins "
        f"{in_lo:g}-{in_hi:g} (1981: LR 59, MR 75)",
        "",
        "  healthy eye holding each horizontal gaze (the fellow eye's command):",
        "  abduction deg |  LR a    MR a  |  LR g    MR g",
    ]
    for row in r["field"]:
        lines.append(f"  {row['abduction_deg']:+13.0f} | {row['LR_a']:.3f}  {row['MR_a']:.3f}  "
                     f"| {row['LR_g']:5.1f}  {row['MR_g']:5.1f}")
    return "\n".join(lines)


def add_arguments(p) -> None:
    add_model_arguments(p)


def main(args) -> str:
    from ..solvers.activation import check_tone
    from ..surgery.arguments import resolve_patient
    from ..surgery.calibrations import default_tone

    pm = resolve_patient(None, force_law=args.force_law, objective=args.objective,
                         paths=args.paths)
    tone = default_tone() if args.tone is None else check_tone(args.tone)
    r = plant_checks(pm.patient, tone=tone)
    return to_json_text(r, indent=2) if args.json else format_plant_checks(r)
