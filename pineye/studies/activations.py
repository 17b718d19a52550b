r"""Activations and muscle forces over the field of gaze: the activation QP as a study.

For every target gaze of a square grid (horizontal and vertical angle from ``-limit`` to
``+limit`` deg in steps of ``step`` deg) the study solves the activation QP of
:mod:`pineye.activation`

.. math:: a^* = \arg\min_{0 \le a \le 1} \| s(A(R) a + b(R)) \|^2 + \alpha \|a - t\mathbf 1\|^2

(s = 1e3: torques in N·mm, alpha in (N·mm)^2, t the tone) for several alphas, tones and QP
back-ends, and evaluates each muscle's tension at that gaze with those activations,
:math:`F_i = F_{max,i}(f_A(l_i) a_i + k_P f_P(l_i))` from :func:`pineye.plant.muscle_state`
(N, and gram-force: 1 g = 9.80665e-3 N).

**Target rotations.** A grid point (h, v) names the gaze direction
:math:`g = (\cos v \cos h,\ \sin v,\ \sigma \cos v \sin h)` in the head frame (x anterior, y
up, z lateral; :math:`\sigma` = +1 right eye, -1 left eye), i.e. h and v are the Fick angles
of the line of sight, h > 0 abduction, v > 0 elevation.

* ``rotations="listing"`` (default): :math:`R = \exp(\theta \hat n)` with
  :math:`n = e_x \times g / |e_x \times g|` and :math:`\theta = \arccos g_x`: the single
  rotation from primary position (straight ahead, x) whose axis lies in Listing's plane, the
  head y-z plane. This is the torsion real eyes adopt (Listing's law); expressed in Fick
  angles it has a small "false torsion" on oblique gaze, reported per row.
* ``rotations="fick"``: :math:`R = R_y(-\sigma h) R_z(v)` (zero Fick torsion;
  :func:`pineye.rotations.rotation_from_fick`).

The two agree on the horizontal and vertical meridians.

**Batching.** A(R), b(R) (:func:`pineye.plant.activation_torque_map`) for all gazes come from
one vmapped, jitted call, the QPs are solved in a numpy loop (6 variables each, ~20-100 µs),
and the tensions from one vmapped, jitted :func:`~pineye.plant.muscle_state` call per
(alpha, tone, solver). ``jit_check`` compares a few batched (A, b) and activations with the
unbatched path (:func:`pineye.activation.activations_holding_gaze`).

**Back-ends.** proxsuite (dense, native box constraints, eps_abs 1e-12) is the reference and
always runs; every other back-end is compared with it: max |a_solver - a_proxsuite| per
(alpha, tone). With alpha > 0 the QP is strictly convex, so its minimiser is unique and
exact back-ends must agree to their tolerance. alpha = 0 is refused: A has rank 3, so six
activations leave a three-dimensional family of minimisers and back-ends would differ
legitimately.

**Measured forces.** The horizontal recti's tensions along the horizontal meridian are
compared with the human measurements in ``data/measured_rectus_forces.csv`` (Collins et al.
1975 and 1981), for each tone at the default alpha with proxsuite. The reference gazes of
those rows (15 deg out of the field, 50 deg into it) are evaluated even when they are off
the grid.
"""

from __future__ import annotations

import json
import math
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..solvers.activation import DEFAULT_ALPHA, activations_holding_gaze, solve_activation_qp
from ..solvers.activation import jit_torque_map
from ..solvers.versions import listing_rotation_to
from ..datafiles import bundled_rows
from ..model.patient import MUSCLES
from ..model.plant import activation_torque_map, muscle_state
from ..model.rotations import fick_from_rotation, rotation_from_fick
from ..units import GRAMS_FORCE_N, NMM_PER_NM
from ..errors import InputError, SolverError
from ..outputs import save_figure

DEFAULT_STEP_DEG = 5.0
DEFAULT_LIMIT_DEG = 30.0
DEFAULT_ALPHAS = (1e-3, 1.0, 100.0)
DEFAULT_SOLVERS = ("proxsuite", "quadprog", "daqp")
REFERENCE_SOLVER = "proxsuite"
ROTATION_CONVENTIONS = ("listing", "fick")
# Beyond ~50 deg the straight-path plant (no globe wrapping) is outside the range its
# reference geometry was built for; the Collins 1981 figures are at 50 deg.
MAX_LIMIT_DEG = 50.0
MAX_POINTS_PER_AXIS = 201
MEASUREMENTS_FILE = "measured_rectus_forces.csv"
HORIZONTAL_RECTI = ("LR", "MR")
# Sign of the clinical horizontal angle that moves the eye into each muscle's field.
FIELD_SIGN = {"LR": +1.0, "MR": -1.0}

SWEEP_CSV = "activation_sweep.csv"
RECTUS_CSV = "rectus_forces_vs_horizontal_gaze.csv"
RECTUS_PNG = "rectus_forces_vs_horizontal_gaze.png"
SUMMARY_JSON = "activation_study.json"


# ----------------------------------------------------------------------------- compiled core


def _fick_rotation(h_raw, v):
    return rotation_from_fick(h_raw, v, 0.0)


@partial(jax.jit, static_argnames="rotations")
def _gaze_setup(gaze, h_raw, v, patient, rotations: str = "listing"):
    """Target rotations, their Fick angles and the torque maps (A, b) of all gazes: one
    compiled call. gaze (n, 3) unit head-frame vectors; h_raw, v (n,) raw Fick angles (rad)."""
    if rotations == "listing":
        Rs = jax.vmap(listing_rotation_to)(gaze)
    else:
        Rs = jax.vmap(_fick_rotation)(h_raw, v)
    A, b = jax.vmap(activation_torque_map, in_axes=(0, None))(Rs, patient)
    return Rs, jax.vmap(fick_from_rotation)(Rs), A, b


_listing_rotations = jax.jit(jax.vmap(listing_rotation_to))
_fick_rotations = jax.jit(jax.vmap(_fick_rotation))


def _tension(R, a, patient):
    return muscle_state(R, a, patient).tension


# Tensions (N) for activations (gaze, 6) at rotations (gaze, 3, 3).
_tensions = jax.jit(jax.vmap(_tension, in_axes=(0, 0, None)))


# ----------------------------------------------------------------------------- inputs


def gaze_axis_deg(step_deg: float, limit_deg: float) -> np.ndarray:
    """Grid angles (deg): multiples of step from -limit to +limit, always including 0."""
    from ..checks import number

    step_deg = number(step_deg, "step", 0.0, MAX_LIMIT_DEG, lo_open=True, unit="deg")
    # A zero limit is a one-gaze "field": refused (the study maps a field of gaze).
    limit_deg = number(limit_deg, "limit (the field's half-width; the range of the "
                       "straight-path plant)", 0.0, MAX_LIMIT_DEG, lo_open=True, unit="deg")
    if step_deg > limit_deg:
        raise InputError(f"step ({step_deg:g} deg) must not exceed the limit "
                         f"({limit_deg:g} deg)")
    k = int(math.floor(limit_deg / step_deg + 1e-9))
    if 2 * k + 1 > MAX_POINTS_PER_AXIS:
        raise InputError(f"a {step_deg:g} deg step over +-{limit_deg:g} deg gives {2 * k + 1} "
                         f"points per axis; at most {MAX_POINTS_PER_AXIS} are allowed")
    return step_deg * np.arange(-k, k + 1, dtype=float)


def gaze_directions(horizontal_deg, vertical_deg, side: float = 1.0) -> np.ndarray:
    """Head-frame unit gaze vectors (n, 3) of clinical Fick angles (deg; + = abduction, up)."""
    h = np.radians(np.asarray(horizontal_deg, dtype=float))
    v = np.radians(np.asarray(vertical_deg, dtype=float))
    return np.stack([np.cos(v) * np.cos(h), np.sin(v), side * np.cos(v) * np.sin(h)], axis=-1)


def target_rotations(horizontal_deg, vertical_deg, side: float = 1.0,
                     rotations: str = "listing"):
    """Rotations (n, 3, 3) that point the line of sight at each gaze (module docstring)."""
    if not isinstance(rotations, str) or rotations not in ROTATION_CONVENTIONS:
        raise InputError(f"rotations must be one of {', '.join(ROTATION_CONVENTIONS)}, "
                         f"got {rotations!r}")
    if rotations == "listing":
        return _listing_rotations(
            jnp.asarray(gaze_directions(horizontal_deg, vertical_deg, side)))
    return _fick_rotations(jnp.asarray(side * np.radians(horizontal_deg)),
                           jnp.asarray(np.radians(vertical_deg)))


def _tones(tone) -> tuple[float, ...]:
    from ..surgery.calibrations import default_tone

    from ..checks import number

    if tone is None:
        return tuple(dict.fromkeys((default_tone(), 0.0)))
    values = _sequence(tone, "tone")
    return tuple(dict.fromkeys(number(t, "tone (activation)", 0.0, 1.0) for t in values))


MAX_SWEEP_VALUES = 8  # tones, alphas or solvers in one study


def _sequence(value, what: str) -> tuple:
    """A number or a short sequence of them as a tuple (InputError when empty or too long)."""
    if isinstance(value, (str, bytes, int, float, np.number)) or np.ndim(value) == 0:
        return (value,)
    if isinstance(value, dict) or not hasattr(value, "__iter__"):
        raise InputError(f"{what} must be a number or a sequence of numbers, got {value!r}")
    values = tuple(value)
    if not 1 <= len(values) <= MAX_SWEEP_VALUES:
        raise InputError(f"give 1 to {MAX_SWEEP_VALUES} values of {what}, got {len(values)}")
    return values


def _alphas(alphas) -> tuple[float, ...]:
    from ..checks import number
    from ..solvers.activation import ALPHA_RANGE

    values = tuple(number(a, "alpha (N·mm)^2 (with alpha = 0 the QP has a 3-dimensional "
                          "family of minimisers: A has rank 3)", 0.0, ALPHA_RANGE[1],
                          lo_open=True)
                   for a in _sequence(alphas, "alpha"))
    return tuple(dict.fromkeys(values))


def _solvers(solvers) -> tuple[str, ...]:
    import qpsolvers

    values = _sequence(solvers, "solvers")
    if not all(isinstance(s, str) for s in values):
        raise InputError(f"solvers must be QP solver names, got {solvers!r}")
    values = tuple(s.lower() for s in values)
    known = set(qpsolvers.available_solvers) | {REFERENCE_SOLVER}
    for s in values:
        if s not in known:
            raise InputError(f"QP solver {s!r} is not installed; available: "
                             f"{', '.join(sorted(known))}")
    # proxsuite is the reference every back-end is compared with: it always runs, first.
    return tuple(dict.fromkeys((REFERENCE_SOLVER,) + values))


def load_measurements() -> list[dict]:
    """Rows of data/measured_rectus_forces.csv (numbers as floats, None when empty)."""
    rows = []
    for r in bundled_rows(MEASUREMENTS_FILE):
        for k in ("into_field_deg", "value_min", "value_max"):
            r[k] = float(r[k]) if r[k].strip() else None
        r["muscles"] = r.pop("muscle").split()
        rows.append(r)
    return rows


def _name(value: float) -> str:
    return f"{value:g}"


def map_file_name(alpha: float, tone: float) -> str:
    return f"activation_maps_alpha{_name(alpha)}_tone{_name(tone)}.png"


def output_names(alphas, tones) -> list[str]:
    """Files the study writes (heatmaps for the reference solver only)."""
    return ([SWEEP_CSV, RECTUS_CSV, RECTUS_PNG, SUMMARY_JSON]
            + [map_file_name(a, t) for t in tones for a in alphas])


# ----------------------------------------------------------------------------- the study


def run_activation_study(out_dir=None, *, force: bool = False,
                         step_deg: float = DEFAULT_STEP_DEG,
                         limit_deg: float = DEFAULT_LIMIT_DEG, alphas=DEFAULT_ALPHAS,
                         solvers=DEFAULT_SOLVERS, tone=None, patient=None,
                         rotations: str = "listing", progress: bool = True) -> dict:
    """Sweep the activation QP over the field of gaze (module docstring for the maths).

    tone: None for both the planning tone (:func:`pineye.surgery.calibrations.default_tone`) and 0 (the
    pure least-activation QP), a number, or a sequence of numbers. patient: None (the
    bundled emmetropic eye), a patient file or a PatientModel. out_dir: when given, writes the
    CSVs, PNGs and JSON summary named by :func:`output_names` (FileExistsError for an existing
    file unless ``force``).

    Returns a dict. Arrays are indexed [tone, alpha, solver, gaze(, muscle)] in the order of
    ``tones``, ``alphas``, ``solvers``, ``horizontal_deg``/``vertical_deg``, MUSCLES:
    ``activations``, ``forces_n``, ``residual_torque_nmm`` (head frame, N·mm), ``kkt``
    (N·mm units). Summaries: ``agreement`` (per back-end, max |a - a_proxsuite|), ``rectus``
    (LR/MR grams vs horizontal gaze per tone), ``measured`` (model vs Collins rows),
    ``jit_check``, ``timing_s`` and ``files``.
    """
    from tqdm.auto import tqdm

    from ..surgery.arguments import resolve_patient

    t_start = time.perf_counter()
    axis = gaze_axis_deg(step_deg, limit_deg)
    alphas, tones, solvers = _alphas(alphas), _tones(tone), _solvers(solvers)
    if not isinstance(rotations, str) or rotations not in ROTATION_CONVENTIONS:
        raise InputError(f"rotations must be one of {', '.join(ROTATION_CONVENTIONS)}, "
                         f"got {rotations!r}")
    paths = None
    if out_dir is not None:
        from . import prepare_outputs

        paths = prepare_outputs(out_dir, output_names(alphas, tones), force=force)
    pm = resolve_patient(patient)
    p = pm.patient
    side = float(p.side)

    # The grid (horizontal-major), then extra gazes on the horizontal meridian: it continues
    # beyond the grid out to the measured rows' gazes (50 deg), at the grid step (at least
    # 5 deg), with those gazes themselves added when they are off the step.
    hh, vv = np.meshgrid(axis, axis, indexing="ij")
    grid_h, grid_v = hh.ravel(), vv.ravel()
    measurements = load_measurements()
    wanted = {FIELD_SIGN[m] * r["into_field_deg"] for r in measurements for m in r["muscles"]}
    reach = max(abs(h) for h in wanted)
    meridian_step = max(float(step_deg), DEFAULT_STEP_DEG)
    k_reach = int(math.floor(reach / meridian_step + 1e-9))
    wanted |= {float(h) for h in meridian_step * np.arange(-k_reach, k_reach + 1)
               if abs(h) > axis[-1] + 1e-9}
    extra_h = np.array(sorted(h for h in wanted if not np.any(np.isclose(axis, h))),
                       dtype=float)
    all_h = np.concatenate([grid_h, extra_h])
    all_v = np.concatenate([grid_v, np.zeros_like(extra_h)])
    n_grid, n_all = grid_h.size, all_h.size

    t0 = time.perf_counter()
    Rs, fick, A_all, b_all = _gaze_setup(
        jnp.asarray(gaze_directions(all_h, all_v, side)), jnp.asarray(side * np.radians(all_h)),
        jnp.asarray(np.radians(all_v)), p, rotations=rotations)
    A_all, b_all = np.asarray(A_all), np.asarray(b_all)
    target_fick_deg = np.degrees(np.asarray(fick))
    t_map = time.perf_counter() - t0
    if not (np.all(np.isfinite(A_all)) and np.all(np.isfinite(b_all))):
        raise SolverError("the torque map (A, b) is not finite at some gaze of the grid")

    shape = (len(tones), len(alphas), len(solvers), n_all)
    acts = np.zeros(shape + (6,))
    residual = np.zeros(shape + (3,))
    kkt = np.zeros(shape)
    solve_time = {s: 0.0 for s in solvers}
    t0 = time.perf_counter()
    with tqdm(total=len(tones) * len(alphas) * len(solvers) * n_all, disable=not progress,
              desc="activation QP", leave=False) as bar:
        for it, t in enumerate(tones):
            for ia, alpha in enumerate(alphas):
                for js, solver in enumerate(solvers):
                    ts = time.perf_counter()
                    for k in range(n_all):
                        r = solve_activation_qp(A_all[k], b_all[k], alpha=alpha, tone=t,
                                                solver=solver)
                        acts[it, ia, js, k] = r.activations
                        residual[it, ia, js, k] = r.residual_torque_nm * NMM_PER_NM
                        kkt[it, ia, js, k] = r.kkt_residual
                    solve_time[solver] += time.perf_counter() - ts
                    bar.update(n_all)
    t_qp = time.perf_counter() - t0

    t0 = time.perf_counter()
    forces = np.zeros(shape + (6,))
    for idx in np.ndindex(*shape[:3]):  # one compiled shape per grid, whatever the cases
        forces[idx] = np.asarray(_tensions(Rs, jnp.asarray(acts[idx]), p))
    t_forces = time.perf_counter() - t0
    for name, arr in (("activations", acts), ("forces", forces), ("residual torques", residual),
                      ("KKT residuals", kkt)):
        if not np.all(np.isfinite(arr)):
            raise SolverError(f"the activation study produced non-finite {name}")

    t0 = time.perf_counter()
    jit_check = _jit_check(Rs, A_all, b_all, acts, alphas, tones, grid_h, grid_v, axis, p)
    t_jit = time.perf_counter() - t0

    ref = solvers.index(REFERENCE_SOLVER)
    agreement = {}
    for js, solver in enumerate(solvers):
        if js == ref:
            continue
        diff = np.max(np.abs(acts[:, :, js] - acts[:, :, ref]), axis=(-2, -1))  # (tone, alpha)
        agreement[solver] = {
            "max_abs_activation_diff": float(np.max(diff)),
            "max_abs_force_diff_n": float(np.max(np.abs(forces[:, :, js] - forces[:, :, ref]))),
            "by_tone_alpha": [{"tone": t, "alpha": a, "max_abs_activation_diff": float(diff[i, j])}
                              for i, t in enumerate(tones) for j, a in enumerate(alphas)],
            "max_kkt_residual": float(np.max(kkt[:, :, js])),
            "mean_solve_time_us": 1e6 * solve_time[solver] / (len(tones) * len(alphas) * n_all),
        }
    reference_stats = {
        "solver": REFERENCE_SOLVER,
        "max_kkt_residual": float(np.max(kkt[:, :, ref])),
        "mean_solve_time_us": 1e6 * solve_time[REFERENCE_SOLVER] / (len(tones) * len(alphas)
                                                                   * n_all),
        "max_residual_torque_nmm": [
            {"tone": t, "alpha": a,
             "grid": float(np.max(np.linalg.norm(residual[i, j, ref, :n_grid], axis=-1)))}
            for i, t in enumerate(tones) for j, a in enumerate(alphas)],
    }

    alpha_cmp = DEFAULT_ALPHA if DEFAULT_ALPHA in alphas else alphas[0]
    rectus, measured = _rectus_comparison(all_h, all_v, axis, forces[:, alphas.index(alpha_cmp),
                                                                    ref],
                                          residual[:, alphas.index(alpha_cmp), ref],
                                          tones, measurements, np.asarray(p.f_max))
    rectus["alpha"] = alpha_cmp
    rectus["solver"] = REFERENCE_SOLVER

    result = {
        "patient": pm.name if pm.path is None else str(pm.path),
        "side": pm.side,
        "pulleys": pm.pulleys,
        "rotations": rotations,
        "step_deg": float(step_deg),
        "limit_deg": float(limit_deg),
        "axis_deg": axis,
        "horizontal_deg": grid_h,
        "vertical_deg": grid_v,
        "target_torsion_fick_deg": target_fick_deg[:n_grid, 2] * side,
        "muscles": MUSCLES,
        "tones": tones,
        "alphas": alphas,
        "solvers": solvers,
        "activations": acts[..., :n_grid, :],
        "forces_n": forces[..., :n_grid, :],
        "residual_torque_nmm": residual[..., :n_grid, :],
        "kkt": kkt[..., :n_grid],
        "agreement": agreement,
        "reference": reference_stats,
        "rectus": rectus,
        "measured": measured,
        "jit_check": jit_check,
        "files": [],
    }
    timing = {"rotations_and_torque_maps": t_map, "qp": t_qp, "forces": t_forces,
              "jit_check": t_jit, "n_qp": int(np.prod(shape))}
    if paths is None:
        timing["total"] = time.perf_counter() - t_start
        result["timing_s"] = timing
        return result
    from ..outputs import writing

    with writing(out_dir, output_names(alphas, tones), force) as tmp:
        final = {str(tmp[name]): str(paths[name]) for name in tmp}
        t0 = time.perf_counter()
        result["files"] = [final[str(f)] for f in _write_outputs(result, tmp)]
        timing["outputs"] = time.perf_counter() - t0
        timing["total"] = time.perf_counter() - t_start
        result["timing_s"] = timing
        _write_summary(result, tmp[SUMMARY_JSON])  # the summary carries the final timing
    return result


def _jit_check(Rs, A_all, b_all, acts, alphas, tones, grid_h, grid_v, axis, p) -> dict:
    """Batched (A, b) and activations against the unbatched path at the primary position
    and the four corners of the grid (first alpha and tone, proxsuite)."""
    lim = float(axis[-1])
    picks = [(0.0, 0.0), (lim, lim), (lim, -lim), (-lim, lim), (-lim, -lim)]
    idx = sorted({int(np.flatnonzero(np.isclose(grid_h, h) & np.isclose(grid_v, v))[0])
                  for h, v in picks})
    dA = db = da = 0.0
    for k in idx:
        A1, b1 = jit_torque_map(Rs[k], p)
        dA = max(dA, float(np.max(np.abs(np.asarray(A1) - A_all[k]))))
        db = max(db, float(np.max(np.abs(np.asarray(b1) - b_all[k]))))
        r = activations_holding_gaze(Rs[k], p, alpha=alphas[0], tone=tones[0])
        da = max(da, float(np.max(np.abs(r.activations - acts[0, 0, 0, k]))))
    return {"n_gazes": len(idx), "max_abs_A_diff_nm": dA, "max_abs_b_diff_nm": db,
            "max_abs_activation_diff": da}


def _rectus_comparison(all_h, all_v, axis, forces, residual, tones, measurements, f_max):
    """LR/MR grams along the horizontal meridian per tone, and the measured rows' checks.

    forces: (tone, gaze, 6) N at the comparison alpha and the reference solver."""
    on_meridian = np.isclose(all_v, 0.0)
    order = np.flatnonzero(on_meridian)[np.argsort(all_h[on_meridian])]
    h_line = all_h[order]
    table = {
        "horizontal_deg": [float(h) for h in h_line],
        "on_grid": [bool(np.any(np.isclose(axis, h))) for h in h_line],
        "by_tone": [],
    }
    for it, t in enumerate(tones):
        entry = {"tone": t}
        for m in HORIZONTAL_RECTI:
            i = MUSCLES.index(m)
            entry[f"{m}_g"] = [float(forces[it, k, i] / GRAMS_FORCE_N) for k in order]
        entry["residual_torque_nmm"] = [float(np.linalg.norm(residual[it, k])) for k in order]
        table["by_tone"].append(entry)

    checks = []
    for row in measurements:
        for m in row["muscles"]:
            i = MUSCLES.index(m)
            h_ref = FIELD_SIGN[m] * row["into_field_deg"]
            k_ref = order[int(np.argmin(np.abs(h_line - h_ref)))]
            # "up to" a value: the model's largest force between primary gaze and the row's
            # gaze is what is compared; ranges and points are compared at the gaze itself.
            span = order[(h_line * np.sign(h_ref) >= -1e-9)
                         & (np.abs(h_line) <= abs(h_ref) + 1e-9)]
            for it, t in enumerate(tones):
                k = span[int(np.argmax(forces[it, span, i]))] if row["kind"] == "upper" else k_ref
                h = float(all_h[k])
                force_n = float(forces[it, k, i])
                value = force_n / GRAMS_FORCE_N if row["unit"] == "g" else force_n / f_max[i]
                lo, hi = row["value_min"], row["value_max"]
                if row["kind"] == "range":
                    verdict = ("inside" if lo <= value <= hi
                               else "below" if value < lo else "above")
                elif row["kind"] == "upper":
                    verdict = "within" if value <= hi else "above"
                else:
                    verdict = f"{value / lo:.2f} x measured"
                checks.append({
                    "id": row["id"], "muscle": m, "tone": t,
                    "into_field_deg": row["into_field_deg"], "horizontal_deg": float(h),
                    "unit": row["unit"], "kind": row["kind"],
                    "measured_min": lo, "measured_max": hi, "model": value, "verdict": verdict,
                    "residual_torque_nmm": float(np.linalg.norm(residual[it, k])),
                    "source": row["source"], "note": row["note"],
                })
    return table, checks


# ----------------------------------------------------------------------------- outputs


def _write_outputs(result: dict, paths: dict) -> list[Path]:
    from . import write_csv

    written = []
    tones, alphas, solvers = result["tones"], result["alphas"], result["solvers"]
    h, v, tors = result["horizontal_deg"], result["vertical_deg"], result["target_torsion_fick_deg"]
    acts, forces = result["activations"], result["forces_n"]
    res, kkt = result["residual_torque_nmm"], result["kkt"]
    ref = solvers.index(REFERENCE_SOLVER)
    fields = (["horizontal_deg", "vertical_deg", "target_fick_torsion_deg", "rotations", "tone",
               "alpha", "solver"] + [f"a_{m}" for m in MUSCLES]
              + [f"force_{m}_n" for m in MUSCLES] + [f"force_{m}_g" for m in MUSCLES]
              + ["residual_torque_x_nmm", "residual_torque_y_nmm", "residual_torque_z_nmm",
                 "residual_torque_norm_nmm", "kkt_residual", "max_abs_diff_vs_proxsuite"])
    rows = []
    for it, t in enumerate(tones):
        for ia, a in enumerate(alphas):
            for js, s in enumerate(solvers):
                for k in range(h.size):
                    row = {"horizontal_deg": float(h[k]), "vertical_deg": float(v[k]),
                           "target_fick_torsion_deg": float(tors[k]),
                           "rotations": result["rotations"], "tone": t, "alpha": a, "solver": s}
                    for i, m in enumerate(MUSCLES):
                        row[f"a_{m}"] = float(acts[it, ia, js, k, i])
                        row[f"force_{m}_n"] = float(forces[it, ia, js, k, i])
                        row[f"force_{m}_g"] = float(forces[it, ia, js, k, i] / GRAMS_FORCE_N)
                    for c, name in enumerate("xyz"):
                        row[f"residual_torque_{name}_nmm"] = float(res[it, ia, js, k, c])
                    row["residual_torque_norm_nmm"] = float(np.linalg.norm(res[it, ia, js, k]))
                    row["kkt_residual"] = float(kkt[it, ia, js, k])
                    row["max_abs_diff_vs_proxsuite"] = float(
                        np.max(np.abs(acts[it, ia, js, k] - acts[it, ia, ref, k])))
                    rows.append(row)
    written.append(write_csv(paths[SWEEP_CSV], fields, rows, comments=(
        f"pineye activation study: patient {result['patient']} ({result['side']} eye, "
        f"{result['pulleys']} pulleys), target rotations '{result['rotations']}'",
        "horizontal + = abduction, vertical + = elevation (deg); torques head frame, N·mm; "
        "alpha in (N·mm)^2; forces = muscle tensions (N, gram-force)",
    )))

    rect = result["rectus"]
    fields = ["horizontal_deg", "on_grid"] + [f"{m}_g_tone{_name(e['tone'])}"
                                              for e in rect["by_tone"] for m in HORIZONTAL_RECTI]
    rows = []
    for k, hk in enumerate(rect["horizontal_deg"]):
        row = {"horizontal_deg": hk, "on_grid": rect["on_grid"][k]}
        for e in rect["by_tone"]:
            for m in HORIZONTAL_RECTI:
                row[f"{m}_g_tone{_name(e['tone'])}"] = e[f"{m}_g"][k]
        rows.append(row)
    written.append(write_csv(paths[RECTUS_CSV], fields, rows, comments=(
        f"horizontal-rectus tensions (gram-force) on the horizontal meridian, alpha "
        f"{rect['alpha']:g} (N·mm)^2, solver {rect['solver']}; + horizontal = abduction",
        "measurements for comparison: pineye/data/" + MEASUREMENTS_FILE,
    )))

    for it, t in enumerate(tones):
        for ia, a in enumerate(alphas):
            fig = heatmap_figure(result["axis_deg"], acts[it, ia, ref],
                                 forces[it, ia, ref] / GRAMS_FORCE_N,
                                 title=(f"{Path(result['patient']).name}: proxsuite, "
                                        f"alpha {a:g} (N·mm)², "
                                        f"tone {t:g}, {result['rotations']} rotations"))
            save_figure(fig, paths[map_file_name(a, t)], dpi=90)
            written.append(paths[map_file_name(a, t)])
    fig = rectus_figure(rect, result["measured"])
    save_figure(fig, paths[RECTUS_PNG], dpi=90)
    written.append(paths[RECTUS_PNG])
    written.append(paths[SUMMARY_JSON])
    return written


def _write_summary(result: dict, path: Path) -> None:
    keys = ("patient", "side", "pulleys", "rotations", "step_deg", "limit_deg", "tones",
            "alphas", "solvers", "agreement", "reference", "rectus", "measured", "jit_check",
            "timing_s", "files")
    summary = {k: result[k] for k in keys}
    summary["muscles"] = list(MUSCLES)
    summary["measurements_file"] = "pineye/data/" + MEASUREMENTS_FILE
    try:
        text = json.dumps(summary, indent=2, allow_nan=False, default=list)
    except ValueError as exc:
        raise InputError(f"the activation study summary holds a non-finite number: {exc}") from None
    from ..outputs import write_text

    write_text(path, text + "\n")


def heatmap_figure(axis_deg, activations, forces_g, title: str = ""):
    """Figure: per-muscle activation (top row) and tension in grams (bottom row) over the
    grid; activations/forces shaped (gaze, 6), gaze horizontal-major on ``axis_deg``.

    Each row is one image of six side-by-side maps (one axes per row draws several times
    faster than twelve): x = horizontal gaze (deg, + abduction), y = vertical (deg, + up)."""
    from matplotlib.figure import Figure

    axis_deg = np.asarray(axis_deg, dtype=float)
    n = len(axis_deg)
    step = float(axis_deg[1] - axis_deg[0]) if n > 1 else 1.0
    width = n * step  # degrees spanned by one map
    gap = 0.25 * width
    fig = Figure(figsize=(15, 5.4))
    gs = fig.add_gridspec(2, 2, width_ratios=[1, 0.012], left=0.05, right=0.94, bottom=0.1,
                          top=0.86, wspace=0.02, hspace=0.38)
    ticks = [axis_deg[0], 0.0, axis_deg[-1]] if n > 1 else [0.0]
    for row, (data, label, cmap) in enumerate(((activations, "activation", "viridis"),
                                               (forces_g, "tension (g)", "magma"))):
        ax = fig.add_subplot(gs[row, 0])
        vmax = float(np.max(data)) or 1.0
        positions, labels = [], []
        for i, m in enumerate(MUSCLES):
            x0 = i * (width + gap)
            grid = np.asarray(data[:, i]).reshape(n, n).T  # rows = vertical, cols = horizontal
            im = ax.imshow(grid, origin="lower", cmap=cmap, vmin=0.0, vmax=vmax,
                           interpolation="nearest",
                           extent=(x0, x0 + width, axis_deg[0] - step / 2,
                                   axis_deg[-1] + step / 2))
            ax.text(x0 + width / 2, axis_deg[-1] + step, f"{m} {label}", ha="center",
                    va="bottom", fontsize=9)
            positions += [x0 + (t - axis_deg[0] + step / 2) for t in ticks]
            labels += [f"{t:g}" for t in ticks]
        ax.set_xlim(-gap / 2, 6 * width + 5.5 * gap)
        ax.set_xticks(positions, labels, fontsize=7)
        ax.set_yticks(ticks, [f"{t:g}" for t in ticks], fontsize=7)
        ax.set_ylabel("vertical (deg, + up)", fontsize=8)
        ax.set_xlabel("horizontal gaze in each map (deg, + abduction)", fontsize=8)
        for spine in ax.spines.values():
            spine.set_visible(False)
        fig.colorbar(im, cax=fig.add_subplot(gs[row, 1]), label=label)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def rectus_figure(rectus: dict, measured: list[dict]):
    """LR and MR tensions (g) against horizontal gaze per tone, with the measured values:
    the Collins 1975 8-12 g band 15 deg out of each field, its ~40 g ceiling and the
    Collins 1981 50 deg points."""
    from matplotlib.figure import Figure

    colour = {"LR": "tab:red", "MR": "tab:blue"}
    styles = ["-", "--", ":", "-."]
    fig = Figure(figsize=(8.5, 5.2))
    ax = fig.subplots()
    h = np.asarray(rectus["horizontal_deg"])
    grid = np.asarray(rectus["on_grid"])
    for it, e in enumerate(rectus["by_tone"]):
        for m in HORIZONTAL_RECTI:
            f = np.asarray(e[f"{m}_g"])
            line, = ax.plot(h, f, styles[it % len(styles)], color=colour[m], lw=0.8, alpha=0.5)
            ax.plot(h[grid], f[grid], styles[it % len(styles)], color=colour[m], marker=".",
                    label=f"model {m}, tone {e['tone']:g}")
    ax.axvspan(h[grid].min(), h[grid].max(), color="0.9", zorder=-1, lw=0,
               label="study grid (beyond: horizontal meridian only)")
    drawn = set()
    for c in measured:
        if c["unit"] != "g" or (c["id"], c["muscle"]) in drawn:
            continue
        drawn.add((c["id"], c["muscle"]))
        x, m = c["horizontal_deg"], c["muscle"]
        if c["kind"] == "range":
            ax.fill_between([x - 2.5, x + 2.5], c["measured_min"], c["measured_max"],
                            color=colour[m], alpha=0.25, lw=0,
                            label=f"Collins 1975, {m} 15° out of field")
        elif c["kind"] == "upper":
            end = FIELD_SIGN[m] * c["into_field_deg"]  # "up to": from primary to that gaze
            ax.hlines(c["measured_max"], min(0.0, end), max(0.0, end), colors=colour[m],
                      linestyles="dotted", label=f"Collins 1975: up to ~40 g in field, {m}")
        else:
            ax.plot([x], [c["measured_min"]], "*", color=colour[m], ms=12,
                    label=f"Collins 1981, {m} at 50° in field")
    ax.set_xlabel("horizontal gaze (deg, + abduction / - adduction)")
    ax.set_ylabel("tension (gram-force)")
    ax.set_title(f"horizontal recti vs gaze (alpha {rectus['alpha']:g} (N·mm)², "
                 f"{rectus['solver']})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.1, top=0.93)
    return fig


# ----------------------------------------------------------------------------- text and CLI


def format_summary(result: dict) -> str:
    """Plain-text tables of :func:`run_activation_study`'s results."""
    n = result["horizontal_deg"].size
    lines = [
        f"pineye study activations: patient {result['patient']} ({result['side']} eye, "
        f"{result['pulleys']} pulleys)",
        f"  {n} gazes (+-{result['limit_deg']:g} deg, step {result['step_deg']:g} deg, "
        f"{result['rotations']} target rotations), alphas "
        + ", ".join(f"{a:g}" for a in result["alphas"]) + " (N·mm)^2, tones "
        + ", ".join(f"{t:g}" for t in result["tones"]) + ", solvers "
        + ", ".join(result["solvers"]),
        f"  {result['timing_s']['n_qp']} QPs; total {result['timing_s']['total']:.2f} s "
        f"(torque maps {result['timing_s']['rotations_and_torque_maps']:.2f} s, "
        f"QP loop {result['timing_s']['qp']:.2f} s, forces {result['timing_s']['forces']:.2f} s"
        + (f", outputs {result['timing_s']['outputs']:.2f} s" if "outputs" in result["timing_s"]
           else "") + ")",
        "",
        "back-end agreement with proxsuite (max over gazes, tones, alphas):",
        f"  {'solver':<10} {'max|da|':>10} {'max|dF| N':>10} {'max KKT':>10} {'us/QP':>8}",
        f"  {REFERENCE_SOLVER:<10} {'(ref)':>10} {'':>10} "
        f"{result['reference']['max_kkt_residual']:10.1e} "
        f"{result['reference']['mean_solve_time_us']:8.0f}",
    ]
    for s, a in result["agreement"].items():
        lines.append(f"  {s:<10} {a['max_abs_activation_diff']:10.1e} "
                     f"{a['max_abs_force_diff_n']:10.1e} {a['max_kkt_residual']:10.1e} "
                     f"{a['mean_solve_time_us']:8.0f}")
    lines += ["", "largest residual torque |A a + b| on the grid (proxsuite, N·mm):"]
    for e in result["reference"]["max_residual_torque_nmm"]:
        lines.append(f"  tone {e['tone']:<6.3g} alpha {e['alpha']:<7g} {e['grid']:.2e}")
    jc = result["jit_check"]
    lines += ["", f"batched vs unbatched at {jc['n_gazes']} gazes: max |dA| "
              f"{jc['max_abs_A_diff_nm']:.1e} N·m, |db| {jc['max_abs_b_diff_nm']:.1e} N·m, "
              f"|da| {jc['max_abs_activation_diff']:.1e}"]
    rect = result["rectus"]
    lines += ["", f"horizontal-rectus tension (g) vs horizontal gaze (+ abduction), alpha "
              f"{rect['alpha']:g}, {rect['solver']}:"]
    head = f"  {'gaze deg':>8}" + "".join(f" {m + ' t=' + format(e['tone'], '.3g'):>11}"
                                          for e in rect["by_tone"] for m in HORIZONTAL_RECTI)
    lines.append(head)
    for k, h in enumerate(rect["horizontal_deg"]):
        mark = "" if rect["on_grid"][k] else "  (beyond the grid)"
        lines.append(f"  {h:8.0f}" + "".join(f" {e[f'{m}_g'][k]:11.1f}" for e in rect["by_tone"]
                                             for m in HORIZONTAL_RECTI) + mark)
    lines += ["", "against measured human forces (data/" + MEASUREMENTS_FILE + "):",
              f"  {'measurement':<26} {'muscle':<6} {'tone':>6} {'gaze':>6} {'measured':>12} "
              f"{'model':>8}  verdict"]
    for c in result["measured"]:
        lo, hi = c["measured_min"], c["measured_max"]
        meas = (f"{lo:g}-{hi:g}" if c["kind"] == "range" else
                f"<= {hi:g}" if c["kind"] == "upper" else f"{lo:g}")
        unit = " g" if c["unit"] == "g" else " Fmax"
        lines.append(f"  {c['id']:<26} {c['muscle']:<6} {c['tone']:6.3g} "
                     f"{c['horizontal_deg']:+6.0f} {meas + unit:>12} {c['model']:8.3g}  "
                     f"{c['verdict']}")
    if result["files"]:
        lines += ["", "wrote:"] + [f"  {f}" for f in result["files"]]
    return "\n".join(lines)


def add_arguments(parser) -> None:
    """Flags of ``pineye study activations``."""
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="write the CSVs, PNG maps and JSON summary into DIR")
    parser.add_argument("--force", action="store_true", help="overwrite existing files")
    parser.add_argument("--step", type=float, default=DEFAULT_STEP_DEG, metavar="DEG",
                        help=f"grid step (default {DEFAULT_STEP_DEG:g} deg)")
    parser.add_argument("--limit", type=float, default=DEFAULT_LIMIT_DEG, metavar="DEG",
                        help=f"grid half-width (default {DEFAULT_LIMIT_DEG:g} deg)")
    parser.add_argument("--alpha", type=float, action="append", metavar="A",
                        help="regularisation weight (N·mm)^2, repeatable (default "
                        + ", ".join(f"{a:g}" for a in DEFAULT_ALPHAS) + ")")
    parser.add_argument("--solver", action="append", metavar="NAME",
                        help="QP back-end, repeatable (default " + ", ".join(DEFAULT_SOLVERS)
                        + "; proxsuite always runs as the reference)")
    parser.add_argument("--tone", type=float, action="append", metavar="T",
                        help="tonic activation, repeatable (default: the planning tone and 0)")
    parser.add_argument("--patient", type=Path, help="patient URDF (default: the bundled "
                        "emmetropic eye)")
    parser.add_argument("--rotations", choices=ROTATION_CONVENTIONS, default="listing",
                        help="target rotations: Listing's plane (default) or zero Fick torsion")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args) -> str:
    """Run ``pineye study activations`` from parsed arguments; return the text to print."""
    result = run_activation_study(
        args.out, force=args.force, step_deg=args.step, limit_deg=args.limit,
        alphas=args.alpha or DEFAULT_ALPHAS, solvers=args.solver or DEFAULT_SOLVERS,
        tone=args.tone, patient=args.patient, rotations=args.rotations,
        progress=not args.no_progress)
    return format_summary(result)
