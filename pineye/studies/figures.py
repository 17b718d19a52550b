"""Matplotlib helpers shared by the studies (no pyplot state: figures are
:class:`matplotlib.figure.Figure` objects saved with the Agg canvas, so they work headless and
never open a window).

Axes are in clinical units: deviation in prism dioptres, recession in mm of sclera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GREY_ZONE = dict(color="0.80", alpha=0.8, linewidth=0)
EYE_COLOURS = ("black", "tab:blue", "tab:orange", "tab:red", "tab:purple", "tab:green")


def new_figure(nrows: int = 1, ncols: int = 1, size=(6.4, 4.4)):
    """A Figure and its axes array (squeezed as matplotlib does)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=True)
    return fig, axes


def save_figure(fig, path, force: bool = False) -> Path:
    """Save ``fig`` at 130 dpi by the output rule (:func:`pineye.outputs.save_figure`)."""
    from ..outputs import save_figure as save

    return save(fig, path, force, dpi=130)


def eye_colour(k: int) -> str:
    return EYE_COLOURS[k % len(EYE_COLOURS)]


def clinical_band(ax, intervals, label="clinical intervals"):
    """Grey band through the validation intervals (linear between PDs) with a bar at each."""
    if not intervals:
        return
    pd = np.array([i.pd for i in intervals])
    lo = np.array([i.min_mm for i in intervals])
    hi = np.array([i.max_mm for i in intervals])
    if len(pd) > 1:
        ax.fill_between(pd, lo, hi, label=label, **GREY_ZONE)
        label = None
    ax.errorbar(pd, 0.5 * (lo + hi), yerr=0.5 * (hi - lo), fmt="none", ecolor="0.45",
                capsize=4, linewidth=1.2, label=label)


def reference_rows(ax, rows, label="published"):
    """Published reference rows: a hatched box for a PD range with a dose range, a bar for a
    dose range at one PD, a diamond for a single dose at one PD. Rows without a PD or with a
    one-sided dose are not drawn."""
    from matplotlib.patches import Rectangle

    labelled = set()

    def once(key, text):
        if key in labelled:
            return None
        labelled.add(key)
        return f"{label} {text}"

    for r in rows:
        if r.pd is None or r.min_mm is None or r.max_mm is None:
            continue
        if r.pd_max is not None and r.pd_max > r.pd:
            ax.add_patch(Rectangle((r.pd, r.min_mm), r.pd_max - r.pd,
                                   max(r.max_mm - r.min_mm, 0.05), fill=False, hatch="//",
                                   edgecolor="0.35", linewidth=0.8,
                                   label=once("box", "dose ranges over PD ranges")))
        elif r.max_mm > r.min_mm:
            ax.plot([r.pd, r.pd], [r.min_mm, r.max_mm], color="0.35", linewidth=2,
                    label=once("bar", "dose ranges"))
        else:
            ax.plot([r.pd], [r.min_mm], marker="D", color="0.35", linestyle="none",
                    label=once("point", "single doses / outcomes"))


def recession_axes(ax, title=None, cap_mm=None):
    ax.set_xlabel("deviation (PD)")
    ax.set_ylabel("recession (mm of sclera)")
    if cap_mm is not None:
        ax.axhline(cap_mm, color="tab:red", linestyle=":", linewidth=1,
                   label=f"{cap_mm:g} mm cap")
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(True, linewidth=0.3)


def tornado(ax, labels, low, high, *, low_label="-1 SD", high_label="+1 SD",
            xlabel="change of recession (mm)", title=None):
    """Horizontal tornado bars: for each parameter the change of the output at -1 SD (low)
    and +1 SD (high) from nominal, sorted so that the largest swing is on top. A missing
    value (None: that run failed) draws no bar and is marked 'failed'."""
    low = [None if v is None else float(v) for v in low]
    high = [None if v is None else float(v) for v in high]
    swing = [abs((h or 0.0) - (lo or 0.0)) for lo, h in zip(low, high)]
    order = np.argsort(swing)  # smallest first: barh draws bottom-up
    y = np.arange(len(labels))
    labelled = set()
    for row, k in enumerate(order):
        pair = [(low[k], "tab:blue", low_label), (high[k], "tab:red", high_label)]
        # the longer bar first, so that a same-signed shorter one stays visible on top
        pair.sort(key=lambda t: -abs(t[0]) if t[0] is not None else 0.0)
        for value, colour, lab in pair:
            if value is None:
                ax.text(0, row, " failed", va="center", fontsize=8)
                continue
            ax.barh(row, value, color=colour, height=0.6,
                    label=None if lab in labelled else lab)
            labelled.add(lab)
    ax.set_yticks(y, [labels[k] for k in order])
    ax.axvline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel(xlabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(True, axis="x", linewidth=0.3)
    return [labels[k] for k in order[::-1]]
