"""Text reports of the surgery layer's results, as the command line and the clinic page
print them: a one- or two-muscle procedure plan (:class:`pineye.surgery.procedures.ProcedurePlan`),
the two-muscle alternatives of a plan beyond its cap, and a pathology fitted to a measured
field (:class:`pineye.surgery.fit.MeasurementFit`). Presentation only: every number is the
result's (PD, deg, mm as the result states them); nothing here computes."""

from __future__ import annotations

from ..surgery.fit import MeasurementFit
from ..surgery.results import Deviation
from ..surgery.procedures import ProcedurePlan


def _dev(d: Deviation) -> str:
    return (f"horizontal {d.horizontal_pd:+.2f} PD, vertical {d.vertical_pd:+.2f} PD, "
            f"torsion {d.torsion_deg:+.2f} deg")


def format_procedure_plan(result: ProcedurePlan) -> str:
    """Human-readable text of a ProcedurePlan (the CLI prints it)."""
    dev = "exotropia" if result.kind == "exo" else "esotropia"
    lines = [f"pineye procedure: {result.procedure} for {result.deviation_pd:g} PD {dev}, "
             f"patient {result.patient} ({result.side} eye)",
             f"  pulleys {result.pulleys}; alpha {result.alpha:g}, tone {result.tone:g}; "
             f"pathology {result.pathology}; force law {result.force_law}; objective "
             f"{result.objective}; muscle paths {result.paths}", ""]
    for e in result.eyes:
        lines.append(f"  {e.role} eye ({e.side}): {e.summary()}")
    lines.append("")
    for d in result.doses:
        chord = "" if d.chord_mm is None else f", chord {d.chord_mm:.2f} mm"
        lines.append(
            f"  {d.eye} eye ({d.side}) {d.muscle} {d.action}: {d.exact_mm:.2f} mm exact -> "
            f"{d.rounded_mm:.1f} mm on the grid{chord}; cap {d.cap_mm:g} mm "
            + ("EXCEEDED" if d.exceeds_cap else "respected"))
    lines += [f"  residual at the exact doses: {_dev(result.residual)}",
              f"  residual at the grid doses:  {_dev(result.rounded_residual)}"]
    if result.residual_at_cap is not None:
        lines.append(f"  residual at the caps:        {_dev(result.residual_at_cap)}")
    if result.candidates:
        lines += ["", f"  split search (criterion: {result.criterion}; PD at the exact recession):",
                  "    resect mm  recess mm  right-left PD  primary-vs-lateral PD"]
        for c in result.candidates:
            if c.feasible:
                lines.append(f"    {c.resection_mm:9.1f}  {c.recession_mm:9.2f}  "
                             f"{c.right_minus_left_pd:+13.2f}  {c.primary_vs_lateral_pd:21.2f}")
            else:
                rec = "--" if c.recession_mm is None else f"{c.recession_mm:.2f}"
                lines.append(f"    {c.resection_mm:9.1f}  {rec:>9}  infeasible: {c.reason}")
    lines += ["", "  lateral incomitance: " + result.incomitance.summary(), "",
              "  " + result.advice, "", "  assumptions:"]
    lines += [f"    - {a}" for a in result.assumptions]
    lines.append(f"  ({result.wall_time_s * 1e3:.0f} ms)")
    return "\n".join(lines)


def format_alternatives(results) -> str:
    """One line per two-muscle alternative (for a unilateral plan beyond its cap)."""
    lines = []
    for r in results:
        state = "BEYOND caps" if r.exceeds_cap else "within caps"
        lines.append(f"  {r.description} ({state}): leaves "
                     f"{r.rounded_residual.horizontal_pd:+.2f} PD; lateral incomitance "
                     f"{r.incomitance.postop.right_minus_left_pd:+.1f} PD right minus left")
    return "\n".join(lines)


KIND_TEXT = {"comitant": "comitant (innervational: the command of every gaze + the offsets)",
             "overacting": "overacting (F_max of {m} scaled)",
             "paretic": "paretic (F_max of {m} scaled)"}


def format_fit(f: MeasurementFit) -> str:
    """The fit as text: the kind, each parameter with its unit and SD, the identifiability
    decision, the residual per position."""
    def value(n, v):
        u = f.parameter_units[n]
        sd = f.parameter_sd[n]
        return f"{n} = {v:+.4f} {u}" + ("  (SD not estimable)" if sd is None
                                          else f" +- {sd:.4f} {u} (1 SD)")

    kind = KIND_TEXT[f.pathology].format(m=f.pathology_muscle)
    lines = [f"  pathology fitted to the measured field: {kind}",
             f"    {f.n_values} values, gazes {f.lateral_deg:g} deg lateral / "
             f"{f.vertical_deg:g} deg vertical"]
    lines += [f"    {value(n, v)}" for n, v in f.parameters.items()]
    lines += [f"    {n} fixed at {v:g} {f.parameter_units[n]} (not identified)"
              for n, v in f.fixed_parameters.items()]
    lines += [f"    identifiability: {f.identifiability}",
              f"    Gauss-Newton {f.iterations} it, "
              f"{'converged' if f.converged else 'NOT converged'}; RMS residual "
              f"{f.rms_residual:.2f} PD",
              f"    {'position':<11} {'meas H':>7} {'model H':>8} {'res H':>7} | {'meas V':>7} "
              f"{'model V':>8} {'res V':>7} | {'res T deg':>9}"]
    for r in f.residuals:
        t = "" if r.residual_torsion_deg is None else f"{r.residual_torsion_deg:+9.2f}"
        mv = "" if r.measured_vertical_pd is None else f"{r.measured_vertical_pd:+7.1f}"
        rv = "" if r.residual_vertical_pd is None else f"{r.residual_vertical_pd:+7.2f}"
        lines.append(f"    {r.position:<11} {r.measured_horizontal_pd:+7.1f} "
                     f"{r.model_horizontal_pd:+8.2f} {r.residual_horizontal_pd:+7.2f} | "
                     f"{mv:>7} {r.model_vertical_pd:+8.2f} {rv:>7} | {t:>9}")
    if f.recession_mm is not None:
        lines.append(f"    {f.muscle} recession for the fitted pathology: r* = "
                     f"{f.recession_mm:.2f} mm")
    lines += [f"    note: {n}" for n in f.notes]
    return "\n".join(lines)
