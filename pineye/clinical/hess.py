r"""Hess-Lancaster chart of the patient's eye, before and after surgery.

The healthy fellow eye fixes each target of the chart; the chart plots where the patient's
eye (the charted eye) points, by the version model of :mod:`pineye.clinical` (Hering's law,
fellow eye = the patient eye's healthy twin). Targets: the centre, the inner field (8 points
at +-15 deg) and the outer field (8 points at +-30 deg), drawn over a 5 deg grid.

Coordinates are Fick angles in degrees, head-referenced as the patient sees the screen: x > 0
toward the patient's right, y > 0 up (for a right eye, x > 0 is abduction). The charted
position of a target is target + the relative deviation of the visual axes (for a unilateral
case exactly the patient eye's Fick angles). A Lancaster screen is a tangent screen; at 30 deg
its coordinates (tan) differ from Fick angles by up to 10 %, so this chart is in angles, not
in screen centimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..checks import require_finite
from ..records import Record
from ..solvers.versions import GazePosition, check_gaze_angle, version_angles
from ..surgery.cases import Case, eyes_in_version, patient_label, unilateral_case
from ..options import ModelOptions, split_options
from ..surgery.calibrations import model_keywords
from ..surgery.procedures import plan_procedure
from ..errors import InputError

INNER_DEG = 15.0
OUTER_DEG = 30.0
GRID_DEG = 5.0
# Ring order for drawing (each ring closed): up, then clockwise as the patient sees it.
RING_DIRECTIONS = (("up", 0, 1), ("up-right", 1, 1), ("right", 1, 0), ("down-right", 1, -1),
                   ("down", 0, -1), ("down-left", -1, -1), ("left", -1, 0), ("up-left", -1, 1))
STAGES = ("preop", "postop")


def hess_positions(inner_deg: float = INNER_DEG, outer_deg: float = OUTER_DEG
                   ) -> tuple[GazePosition, ...]:
    """Centre, inner ring and outer ring targets (head-referenced Fick angles, deg)."""
    inner = check_gaze_angle(inner_deg, "inner field")
    outer = check_gaze_angle(outer_deg, "outer field")
    if outer <= inner:
        raise InputError(f"the outer field ({outer:g} deg) must lie outside the inner "
                            f"field ({inner:g} deg)")
    out = [GazePosition("centre", 0.0, 0.0)]
    for ring, a in (("inner", inner), ("outer", outer)):
        out += [GazePosition(f"{ring} {name}", sx * a, sy * a) for name, sx, sy in RING_DIRECTIONS]
    return tuple(out)


@dataclass(frozen=True)
class HessPoint(Record):
    """One chart target and where the charted eye points (deg; x + = patient's right, y + =
    up): ``name`` and ``ring`` ("centre", "inner", "outer"); ``target_x_deg``,
    ``target_y_deg``: the target the fixing eye fixes; ``preop_x_deg``, ``preop_y_deg``,
    ``postop_x_deg``, ``postop_y_deg``: where the charted eye points before and after
    surgery (post-op None without operations)."""

    name: str
    ring: str  # "centre", "inner", "outer"
    target_x_deg: float
    target_y_deg: float
    preop_x_deg: float
    preop_y_deg: float
    postop_x_deg: float | None
    postop_y_deg: float | None


@dataclass(frozen=True)
class HessChart(Record):
    """A Hess-Lancaster chart of the patient's eye (:func:`hess_chart`), before and after
    surgery. ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes: ``patient``; ``charted_eye``: the patient's eye ("right"/"left");
    ``fixing_eye``: the eye that fixes the targets (the fellow); ``kind`` ("exo"/"eso") and
    ``deviation_pd`` (PD): what was planned for; ``procedure``: the surgery, in words;
    ``operations``: the operations charted post-op (dicts of eye, muscle, action,
    amount_mm); ``inner_deg``, ``outer_deg``: the two rings' eccentricity (deg);
    ``grid_deg``: the chart's grid step (deg); ``points``: the :class:`HessPoint` of each
    target (centre, inner ring, outer ring); ``notes``, ending with the published
    field-of-gaze targets the chart misses, one line each (:func:`hess_target_misses`).
    """

    patient: str
    charted_eye: str
    fixing_eye: str
    kind: str
    deviation_pd: float
    procedure: str
    operations: list[dict]
    inner_deg: float
    outer_deg: float
    grid_deg: float
    points: list[HessPoint]
    notes: list[str] = field(default_factory=list)

    def has_postop(self) -> bool:
        return bool(self.points) and self.points[0].postop_x_deg is not None


def _charted(positions, angles, side_sign: float):
    """(x, y) deg of the charted eye: target + relative deviation, head-referenced."""
    xs, ys = [], []
    for p, d in zip(positions, angles.relative_rad):
        xs.append(p.horizontal_deg + side_sign * math.degrees(d[0]))
        ys.append(p.vertical_deg + math.degrees(d[1]))
    return xs, ys


# The chart's grid spacing (deg): finer than 1 deg is unreadable (and costs a line per step).
GRID_RANGE_DEG = (1.0, 15.0)


def check_grid(grid_deg) -> float:
    """The chart grid spacing (deg) in ``GRID_RANGE_DEG``, or InputError."""
    from ..checks import number

    return number(grid_deg, "grid spacing", *GRID_RANGE_DEG, unit="deg")


def hess_chart_for(case: Case, operations=(), *, procedure: str = "none",
                   inner_deg: float = INNER_DEG, outer_deg: float = OUTER_DEG,
                   grid_deg: float = GRID_DEG) -> HessChart:
    """The chart of a case before and (if ``operations``) after surgery."""
    grid = check_grid(grid_deg)
    positions = hess_positions(inner_deg, outer_deg)
    cache = case.cache()
    pm = case.patient_eye.model
    s = 1.0 if pm.side == "right" else -1.0
    pre_x, pre_y = _charted(positions, version_angles(positions, eyes_in_version(case), cache), s)
    post_x = post_y = [None] * len(positions)
    if operations:
        post_x, post_y = _charted(
            positions, version_angles(positions, eyes_in_version(case, operations), cache), s)
    points = [HessPoint(p.name, p.name.split()[0], p.horizontal_deg, p.vertical_deg,
                        px, py, qx, qy)
              for p, px, py, qx, qy in zip(positions, pre_x, pre_y, post_x, post_y)]
    other = "left" if pm.side == "right" else "right"
    chart = HessChart(
        patient=patient_label(pm),
        charted_eye=pm.side,
        fixing_eye=other + " (fellow, " + ("healthy" if len(case.eyes) == 1 else "operated") + ")",
        kind=case.kind,
        deviation_pd=case.deviation_pd,
        procedure=procedure,
        operations=[op.to_dict() for op in operations],
        inner_deg=float(positions[1].vertical_deg),
        outer_deg=float(positions[9].vertical_deg),
        grid_deg=grid,
        points=points,
        notes=["coordinates: Fick angles (deg), x + = patient's right, y + = up",
               "fellow eye fixes; innervation = the patient eye's healthy twin's (Hering)"],
    )
    chart.notes.extend(hess_target_misses(chart))
    require_finite(chart, "Hess chart")
    return chart


#: a horizontal surgery leaves the chart's vertical extent within this of the pre-op one (deg)
VERTICAL_EXTENT_DEG = 2.0


def vertical_extent_deg(chart: HessChart, stage: str) -> tuple[float, float]:
    """(highest, lowest) charted elevation (deg) of the outer ring at ``stage``."""
    ys = [getattr(p, f"{stage}_y_deg") for p in chart.points if p.ring == "outer"]
    return max(ys), min(ys)


def hess_target_misses(chart: HessChart) -> list[str]:
    """A line for each published target the chart misses: after a horizontal surgery the
    outer ring's highest and lowest charted points move by at most ``VERTICAL_EXTENT_DEG``
    (no vertical effect of a horizontal surgery: Struck & Daley 2013; Cho & Lee 2014)."""
    if not chart.has_postop() or any(op["muscle"] not in ("LR", "MR")
                                     for op in chart.operations):
        return []
    (up0, down0), (up1, down1) = (vertical_extent_deg(chart, s) for s in STAGES)
    if max(abs(up1 - up0), abs(down1 - down0)) <= VERTICAL_EXTENT_DEG:
        return []
    return [f"target missed: the vertical extent moves from {up0:+.1f} / {down0:+.1f} to "
            f"{up1:+.1f} / {down1:+.1f} deg after a horizontal surgery (target within "
            f"{VERTICAL_EXTENT_DEG:g} deg; Struck & Daley 2013, Cho & Lee 2014); what would "
            "decide it: the path of a recessed rectus in up and down gaze by MRI; "
            "`pineye study comitance` splits it by source"]


def hess_chart(deviation_pd: float, kind: str = "exo", *, procedure: str = "unilateral",
               recession_mm: float | None = None, inner_deg: float = INNER_DEG,
               outer_deg: float = OUTER_DEG, grid_deg: float = GRID_DEG, muscle=None,
               patient=None, cap_mm=None, options: ModelOptions | None = None,
               **keywords) -> HessChart:
    """Hess-Lancaster chart data for a deviation, before and after a planned procedure
    ("unilateral": ``recession_mm``, default the plan's 0.5 mm grid recession; "bilateral";
    "recess-resect"; "none": pre-operative only). ``options`` and ``keywords`` as in
    :func:`pineye.clinical.ninegaze.nine_gaze` (the option fields, then the procedure's)."""
    hess_positions(inner_deg, outer_deg)  # the chart's own arguments, before any solve
    opts, procedure_kwargs = split_options(options, keywords)
    from ..checks import choice

    choice(procedure, "procedure", ("unilateral", "bilateral", "recess-resect", "none"))
    check_grid(grid_deg)
    if procedure == "none":
        case = unilateral_case(deviation_pd, kind, muscle=muscle, patient=patient,
                               **model_keywords(opts))
        return hess_chart_for(case, (), procedure="none", inner_deg=inner_deg,
                              outer_deg=outer_deg, grid_deg=grid_deg)
    result = plan_procedure(deviation_pd, kind, procedure, recession_mm=recession_mm,
                            muscle=muscle, patient=patient, cap_mm=cap_mm, options=opts,
                            **procedure_kwargs)
    return hess_chart_for(result.case, result.operations_performed(),
                          procedure=result.description, inner_deg=inner_deg,
                          outer_deg=outer_deg, grid_deg=grid_deg)


# ----------------------------------------------------------------------------- plotting


def _ring(points, ring, stage):
    pts = [p for p in points if p.ring == ring]
    xs = [getattr(p, f"{stage}_x_deg") for p in pts]
    ys = [getattr(p, f"{stage}_y_deg") for p in pts]
    return xs + xs[:1], ys + ys[:1]


def hess_figure(chart: HessChart, stages=None):
    """The chart as a matplotlib ``Figure`` (the Figure API: no pyplot, the caller's backend
    untouched): one panel per stage ("preop", "postop"; default: those the chart has), target
    grid and targets in grey/black, the charted eye's positions connected per field."""
    from matplotlib.figure import Figure

    stages = (STAGES if chart.has_postop() else ("preop",)) if stages is None else tuple(stages)
    for st in stages:
        if not isinstance(st, str) or st not in STAGES:
            raise InputError(f"unknown chart stage {st!r} (preop, postop)")
        if st == "postop" and not chart.has_postop():
            raise InputError("the chart has no post-operative positions")
    require_finite(chart, "Hess chart")
    coords = [abs(v) for p in chart.points for st in stages
              for v in (getattr(p, f"{st}_x_deg"), getattr(p, f"{st}_y_deg"))]
    lim = chart.grid_deg * math.ceil((max(coords + [chart.outer_deg]) + chart.grid_deg)
                                     / chart.grid_deg)
    fig = Figure(figsize=(5.2 * len(stages), 5.5))
    axes = fig.subplots(1, len(stages), squeeze=False)[0]
    dev = "exotropia" if chart.kind == "exo" else "esotropia"
    colours = {"preop": "tab:red", "postop": "tab:blue"}
    for ax, st in zip(axes, stages):
        ticks = np.arange(-lim, lim + 1e-9, chart.grid_deg)
        ax.hlines(ticks, -lim, lim, color="0.88", lw=0.6, zorder=0)  # one artist per family
        ax.vlines(ticks, -lim, lim, color="0.88", lw=0.6, zorder=0)
        ax.axhline(0, color="0.6", lw=0.8, zorder=0)
        ax.axvline(0, color="0.6", lw=0.8, zorder=0)
        for ring in ("inner", "outer"):
            tx, ty = _ring(chart.points, ring, "target")
            ax.plot(tx, ty, color="0.3", lw=0.8, ls="--", zorder=1)
            ex, ey = _ring(chart.points, ring, st)
            inner = ring == "inner"
            size = chart.inner_deg if inner else chart.outer_deg
            ax.plot(ex, ey, color=colours[st], lw=1.8 if inner else 1.2,
                    ls="-" if inner else "-.", marker="o" if inner else "D", ms=4, zorder=3,
                    label=f"{ring} field ({size:g} deg)")
        ax.plot([p.target_x_deg for p in chart.points], [p.target_y_deg for p in chart.points],
                "k+", ms=7, zorder=2, label="targets (fellow eye fixing)")
        centre = next(p for p in chart.points if p.ring == "centre")
        ax.plot([getattr(centre, f"{st}_x_deg")], [getattr(centre, f"{st}_y_deg")], "s",
                color=colours[st], ms=6, zorder=4, label="primary position")
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("horizontal gaze (deg), + = patient's right")
        ax.set_ylabel("vertical gaze (deg), + = up")
        when = "pre-operative" if st == "preop" else f"after {chart.procedure}"
        ax.set_title(f"{Path(chart.patient).stem}: {chart.charted_eye} eye "
                     f"({chart.fixing_eye.split()[0]} fixing)\n{chart.deviation_pd:g} PD {dev}; "
                     f"{when}", fontsize=9)
        ax.legend(loc="lower left", fontsize=7, framealpha=0.9)
    fig.subplots_adjust(left=0.09 / len(stages) + 0.03, right=0.98, bottom=0.1, top=0.9,
                        wspace=0.25)
    return fig


def plot_hess(chart: HessChart, path, stages=None, *, dpi: int = 120,
              force: bool = False) -> Path:
    """Write :func:`hess_figure` as an image (format from the file name, e.g. PNG), by the
    output rule (:func:`pineye.outputs.save_figure`: atomic, no overwrite without ``force``)."""
    from ..checks import count
    from ..outputs import save_figure

    return save_figure(hess_figure(chart, stages), path, force, "Hess chart",
                       dpi=count(dpi, "dpi", 10, 1200))
