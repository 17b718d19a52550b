"""The dose under uncertainty as the clinic reads it: the probability table as text and the
probability-of-success figure.

The computation is :func:`pineye.surgery.uncertainty.dose_uncertainty` (a
:class:`~pineye.surgery.uncertainty.DoseUncertainty`); this module only presents it, as
``pineye plan --uncertainty`` prints and plots it and the web page shows it. Probabilities
are fractions of the drawn eyes; deviations in PD (+ = exo), doses in mm.
"""

from __future__ import annotations

from ..model.perturbations import ANTAGONIST
from ..surgery.uncertainty import OVERCORRECTION_PD, DoseUncertainty


def format_uncertainty(u: DoseUncertainty) -> str:
    """The probability table as ``pineye plan --uncertainty`` prints it."""
    dev = "exotropia" if u.kind == "exo" else "esotropia"
    other = "eso" if u.kind == "exo" else "exo"
    drop = ", ".join(f"{k} {v}" for k, v in u.dropped.items() if v) or "none"
    what = {"unilateral": f"{u.muscle} recession",
            "bilateral": f"bilateral {u.muscle} recession (the dose in each eye)",
            "recess-resect": f"{u.muscle} recession + {ANTAGONIST[u.muscle]} resection "
                             f"{u.resection_mm:g} mm (the plan's split)"}[u.procedure]
    lines = [
        f"  dose under uncertainty: {u.deviation_pd:g} PD {dev}, {what}, "
        f"patient {u.patient}",
        f"    {u.draws} drawn eyes (seed {u.seed}; {u.n_valid} used, dropped: {drop}): "
        f"{u.distribution}",
        f"    {'dose mm':>8} {'nominal':>8} {'mean':>7} {'SD':>6} {'5%':>7} {'95%':>7} "
        f"{'P<=5PD':>7} {'P<=10PD':>8} {'over>10':>8} {'under>10':>9}",
    ]
    for o in u.options:
        tag = ("  <- nominal" if o.recession_mm == u.nominal_option_mm else "") + (
            "  <- best" if o.recession_mm == u.best_option_mm else "")
        lines.append(
            f"    {o.recession_mm:8.1f} {o.nominal_residual_pd:+8.2f} {o.mean_pd:+7.2f} "
            f"{o.sd_pd:6.2f} {o.q05_pd:+7.2f} {o.q95_pd:+7.2f} {o.p_within_5:7.1%} "
            f"{o.p_within_10:8.1%} {o.p_over_10:8.1%} {o.p_under_10:9.1%}{tag}")
    lines.append(f"    pathology: {u.pathology_detail}; 'nominal' = the plan's eye")
    if u.procedure == "bilateral":
        lines.append("    both eyes: the fellow eye is the drawn eye's mirror image (the plan's "
                     "assumption), each carrying half the deviation angle")
    lines.append(f"    post-operative primary deviation in PD (+ exo / - eso); over = consecutive "
                 f"{other}tropia beyond {OVERCORRECTION_PD:g} PD")
    if u.best_differs:
        lines.append(f"    the option most likely to succeed ({u.best_option_mm:.1f} mm) DIFFERS "
                     f"from the nominal plan ({u.nominal_option_mm:.1f} mm)")
    else:
        lines.append(f"    the nominal option ({u.nominal_option_mm:.1f} mm) is also the one most "
                     "likely to succeed (P within 10 PD, then within 5 PD)")
    lines.append(f"    r*: nominal {u.nominal_recession_mm:.2f} mm; over the draws mean "
                 f"{u.recession_mean_sampled_mm:.2f} mm, SD {u.recession_sd_sampled_mm:.3f} mm "
                 f"(sampled) vs {u.recession_sd_gradient_mm:.3f} mm (first order, implicit "
                 "gradients)")
    if u.gradient:
        lines.append("    dr*/dtheta x 1 SD (mm): " + ", ".join(
            f"{g.parameter} {g.derivative_mm:+.3f}" for g in u.gradient))
    lines.append(f"    ({u.wall_time_s * 1e3:.0f} ms)")
    return "\n".join(lines)


def uncertainty_figure(u: DoseUncertainty):
    """Probability vs dose as a matplotlib ``Figure``: within 5 PD, within 10 PD,
    over-correction beyond 10 PD."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    d = [o.recession_mm for o in u.options]
    ax.plot(d, [o.p_within_10 for o in u.options], "o-", label="|dev| <= 10 PD (success)")
    ax.plot(d, [o.p_within_5 for o in u.options], "s-", label="|dev| <= 5 PD")
    ax.plot(d, [o.p_over_10 for o in u.options], "^-", color="tab:red",
            label="over-correction > 10 PD")
    ax.axvline(u.nominal_option_mm, color="grey", ls="--", label="nominal option")
    if u.best_differs:
        ax.axvline(u.best_option_mm, color="tab:green", ls=":", label="best option")
    ax.set_xlabel(f"{u.muscle} recession (mm, 0.5 mm grid)")
    ax.set_ylabel("probability")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{u.deviation_pd:g} PD {'exo' if u.kind == 'exo' else 'eso'}tropia, "
                 f"{u.n_valid} drawn eyes (seed {u.seed})", fontsize=9)
    ax.legend(fontsize=7)
    return fig


def plot_uncertainty(u: DoseUncertainty, path, force: bool = False):
    """Write :func:`uncertainty_figure` as an image (PNG), by the output rule
    (:func:`pineye.outputs.save_figure`)."""
    from ..outputs import save_figure

    return save_figure(uncertainty_figure(u), path, force, "uncertainty plot", dpi=130)


__all__ = ["format_uncertainty", "uncertainty_figure", "plot_uncertainty"]
