r"""Univariate sensitivity of the planned recession.

**Design.** For each eye model (default: the shipped emmetropic, -3, -6, -9 D patients) each
of six parameters is set to -1 SD and to +1 SD with the others nominal (``data/
sensitivity_parameters.csv`` gives the SDs, sources and how each change is applied), and
the whole pipeline runs for each deviation D of the grid (default 15-40 PD in 1 PD steps):
healthy activations of the perturbed eye -> pathology fit -> recession r*. With the nominal
runs that is 4 eyes x (1 + 6 x 2) designs x 26 PD = 1,352 pipeline runs (1,248 perturbed).

The perturbed patient is the loaded pytree changed in place of the file
(``Patient.replace``; no URDF is written) and checked (:func:`check_patient`): insertions on
the sclera, origins and pulleys clear of the globe, every muscle inside its force-length
curves. The six changes (see the CSV):

* eye size +-4 %: semi-axes and insertions scaled about the globe centre (an isotropic
  change of the globe; origins and pulleys stay in the orbit);
* operated-muscle insertion +-0.8 mm antero-posterior (the LR's for exotropia, the MR's for
  esotropia; the parameter keeps the name ``lr_insertion_ap`` of a design for exotropia):
  moved along the sclera on the recession path, + posterior;
* operated-muscle pulley +-2.0 mm vertical (y of its primary-gaze position);
* operated-muscle tendon slack +-5 %;
* passive force scale +-15 % (all muscles);
* antagonist maximal force +-15 %: MR for exotropia (LR for esotropia).

**Outputs.** Every run (status ``ok`` or why it failed; a failed run leaves its numeric cells
empty), the tornado at one eye and deviation (default -9 D, 25 PD: r*(+1 SD) - r*(nominal)
and r*(-1 SD) - r*(nominal) per parameter, sorted by swing :math:`|r_+ - r_-|`), and per eye
and D a 1-SD band

.. math:: \sigma_r(D) = \sqrt{\textstyle\sum_p \left(\tfrac{r_{p+}(D) - r_{p-}(D)}{2}\right)^2}
          \quad (\text{mm}),

the root-sum-square of the half swings: the linearised 1-SD spread if the six parameters
were independent (it is not an envelope; a parameter whose -1 or +1 SD run failed is left
out and ``n_parameters`` says how many entered).

**Speed.** The designs of an eye are perturbed in one vmapped program and checked together;
each valid design's healthy activation QP is solved once by proxsuite (its failure is the
design's status). Then every run (designs x deviations, all eyes) goes through one compiled
program under ``vmap``, the plan program's steps up to r*
(:data:`pineye.surgery.planner.batched_plan_recession`: activations, pathology fit and
recession in one XLA program, the QPs solved in JAX, without the plan's what-ifs), in
calls of ``LANES`` lanes: a fixed shape, so one compilation serves a study of any size. A
run the program does not answer (a QP failing its KKT test in JAX, a fit that did not
converge) is run again by the host pipeline (:func:`.pipeline.planned_recession`,
proxsuite), whose r* and status are those of a single run; the two paths agree to ~1e-8 mm
on every r* of the default design. Once compiled the 1,352 runs take under a second
(``pineye bench``); run one by one they took about 15 s.
"""

from __future__ import annotations

from ..outputs import writing

import math
import time
from dataclasses import dataclass, field

import jax
import numpy as np

from ..model.physical import physical_problems
from ..model.perturbations import (ANTAGONIST, OPERATED, PARAMETER_NAMES, SensitivityParameter,
                                   load_parameters, one_parameter_deltas, perturbed_patient,
                                   perturbed as perturbed_by)
from ..solvers.activation import DEFAULT_ALPHA
from ..surgery import arguments, calibrations, stepwise
from ..surgery.batch import stack_patients
from ..surgery.operations import default_caps_mm
from ..surgery.pathology import DEFAULT_PATHOLOGY, pathological_muscle, ratio_range_for
from ..surgery.planner import batched_plan_recession
from ..surgery.recession import read_recession_fit
from ..units import rad_from_pd
from . import prepare_outputs, resolve_eye, resolve_eyes, write_csv
from .pipeline import planned_recession, with_patient
from ..errors import PineyeError, InputError, Status

DEFAULT_PDS = tuple(float(x) for x in range(15, 41))
TORNADO_EYE, TORNADO_PD = "-9 D", 25.0
FILES = ("sensitivity_runs.csv", "sensitivity_tornado.csv", "sensitivity_bands.csv",
         "sensitivity_tornado.png", "sensitivity_bands.png")


# ----------------------------------------------------------------------------- perturbations


def perturbed(patient, parameter: SensitivityParameter, sign: int, kind: str = "exo"):
    """The patient pytree with ``parameter`` at ``sign`` (-1 or +1) SD, by the rules of
    :func:`pineye.model.perturbations.perturbed_patient` (the operated muscle of ``kind`` and
    its antagonist)."""
    return perturbed_by(patient, parameter, sign, kind)


def check_patient(patient) -> None:
    """InputError naming why a (perturbed) pytree is not a physical eye: the checks every
    patient passes (:mod:`pineye.model.physical`, the loader's, over the +-30 deg field)."""
    problem = physical_problems(patient)[0]
    if problem is not None:
        raise InputError(problem)


# ----------------------------------------------------------------------------- the study


@dataclass(frozen=True)
class SensitivityRun:
    eye: str
    refraction_d: float | None
    parameter: str  # "nominal" or a parameter name
    sign: int  # -1, 0 (nominal), +1
    change: str  # e.g. "+4 %", "-0.8 mm"
    pd: float
    recession_mm: float | None
    force_ratio: float | None
    delta_mm: float | None  # r* - r*(nominal) of the same eye and PD
    status: str


@dataclass(frozen=True)
class TornadoBar:
    parameter: str
    label: str
    low_delta_mm: float | None  # -1 SD
    high_delta_mm: float | None  # +1 SD
    swing_mm: float | None  # |r(+1) - r(-1)|
    # dr*/dtheta x 1 SD from the implicit derivatives (one reverse pass), to set beside the
    # half swing (r(+1) - r(-1)) / 2
    gradient_mm: float | None = None


@dataclass(frozen=True)
class Band:
    eye: str
    pd: float
    nominal_mm: float | None
    sd_rss_mm: float | None
    n_parameters: int
    status: str


@dataclass(frozen=True)
class SensitivityResults:
    kind: str
    tone: float
    pds: tuple
    eyes: tuple
    parameters: tuple[SensitivityParameter, ...]
    runs: tuple[SensitivityRun, ...]
    tornado_eye: str
    tornado_pd: float
    tornado: tuple[TornadoBar, ...]  # sorted by swing, largest first
    bands: tuple[Band, ...]
    wall_time_s: float
    files: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return len(self.runs)

    @property
    def n_failed(self) -> int:
        return sum(r.status != "ok" for r in self.runs)


def _change_text(p: SensitivityParameter, sign: int) -> str:
    if p.sd_unit == "relative":
        return f"{sign * p.sd * 100:+g} %"
    return f"{sign * p.sd:+g} mm"


def _designs(parameters):
    yield None, 0
    for p in parameters:
        for sign in (-1, 1):
            yield p, sign


def _pick(values, wanted, what):
    if wanted in values:
        return wanted
    return None if not values else values[-1] if what == "eye" else min(
        values, key=lambda v: (abs(v - wanted), v))


def _check_tornado(tornado_eye, tornado_pd, eyes, pds, kind):
    """The tornado's eye (one of ``eyes``, by label or an alias of resolve_eye) and deviation
    (a valid deviation within the design's PD range), checked before any run."""
    from ..checks import number

    labels = [e.label for e in eyes]
    label = tornado_eye if isinstance(tornado_eye, str) and tornado_eye in labels else None
    if label is None:
        try:
            label = resolve_eye(tornado_eye).label
        except (ValueError, TypeError):
            label = None
    if label not in labels:
        if tornado_eye == TORNADO_EYE:  # the default: the last eye when -9 D is not studied
            label = labels[-1]
        else:
            raise InputError(f"tornado eye {tornado_eye!r} is not one of the study's eyes "
                             f"({', '.join(labels)})")
    pd = number(tornado_pd, "tornado deviation (PD)", 0.0, arguments.MAX_DEVIATION_PD,
                lo_open=True, unit="PD")
    arguments.check_pathology_input(pd, kind, None)
    if tornado_pd != TORNADO_PD and not min(pds) <= pd <= max(pds):
        raise InputError(f"tornado deviation {pd:g} PD is outside the study's deviations "
                         f"{min(pds):g}-{max(pds):g} PD")
    return label, pd


def run_sensitivity_study(out_dir=None, *, pds=DEFAULT_PDS, eyes=None, kind: str = "exo",
                          progress: bool = True, force: bool = False, tone=None,
                          parameters=None, tornado_eye: str = TORNADO_EYE,
                          tornado_pd: float = TORNADO_PD, table=None) -> SensitivityResults:
    """Run the univariate design (module docstring); write the files when ``out_dir`` is
    given (checked before the runs). ``eyes``: None (four shipped eyes) or names/paths.
    The tornado is drawn at ``tornado_eye`` / ``tornado_pd`` (the last eye and the nearest PD
    of the design when these are not in it). ``table``: the clinical table (path or
    ClinicalTable; bundled by default) drawn as the grey zone of the band plot."""
    from .clinical import ClinicalTable, load_clinical_table
    t_start = time.perf_counter()
    from . import check_deviations
    from ..checks import choice, number

    choice(kind, "kind", tuple(arguments.KINDS))
    pds = check_deviations(pds)
    for p in pds:
        arguments.check_pathology_input(p, kind, None)
    eyes = resolve_eyes(eyes)
    tornado_eye, tornado_pd = _check_tornado(tornado_eye, tornado_pd, eyes, pds, kind)
    parameters = load_parameters() if parameters is None else tuple(parameters)
    if out_dir is not None or table is not None:  # the table only feeds the plot
        table = table if isinstance(table, ClinicalTable) else load_clinical_table(table)
    if out_dir is not None:
        prepare_outputs(out_dir, FILES, force)
    tone = calibrations.default_tone() if tone is None else number(tone, "tone (activation)", 0, 1)

    from tqdm.auto import tqdm

    n_designs = 1 + 2 * len(parameters)
    bar = tqdm(total=len(eyes) * n_designs * len(pds), disable=not progress,
               desc="sensitivity", unit="run", leave=False)
    try:
        designs = [d for eye in eyes for d in _eye_designs(eye, parameters, kind, tone)]
        planned = _planned_recessions(designs, pds, kind, tone, bar)
    finally:
        bar.close()
    runs = []
    for d in designs:  # each eye's nominal design comes first
        if d.parameter is None:
            nominal = {}  # PD -> r* (mm) of the eye's nominal runs
        name = "nominal" if d.parameter is None else d.parameter.name
        change = "nominal" if d.parameter is None else _change_text(d.parameter, d.sign)
        for pd in pds:
            r, ratio, run_status = planned.get((id(d), pd), (None, None, d.status))
            if d.parameter is None and r is not None:
                nominal[pd] = r
            delta = (r - nominal[pd]) if (r is not None and pd in nominal) else None
            runs.append(SensitivityRun(d.eye.label, d.eye.refraction_d, name, d.sign, change,
                                       pd, r, ratio, delta, run_status))

    by_key = {(r.eye, r.parameter, r.sign, r.pd): r for r in runs}
    labels = [e.label for e in eyes]
    try:  # accept the aliases of resolve_eye ("m9", "-9D", a path) for the tornado's eye
        tornado_eye = resolve_eye(tornado_eye).label
    except ValueError:
        pass
    t_eye = _pick(labels, tornado_eye, "eye")
    t_pd = _pick(list(pds), float(tornado_pd), "pd")
    tornado = []
    for p in parameters:
        lo = by_key[t_eye, p.name, -1, t_pd].delta_mm
        hi = by_key[t_eye, p.name, 1, t_pd].delta_mm
        tornado.append(TornadoBar(p.name, p.label, lo, hi,
                                  abs(hi - lo) if lo is not None and hi is not None else None))
    tornado = _with_gradients(tornado, eyes, t_eye, t_pd, kind, tone)
    tornado.sort(key=lambda b: -1.0 if b.swing_mm is None else -b.swing_mm)
    tornado.sort(key=lambda b: b.swing_mm is None)  # failed bars last

    bands = []
    for eye in labels:
        for pd in pds:
            nom = by_key[eye, "nominal", 0, pd].recession_mm
            halves = []
            for p in parameters:
                lo = by_key[eye, p.name, -1, pd].recession_mm
                hi = by_key[eye, p.name, 1, pd].recession_mm
                if lo is not None and hi is not None:
                    halves.append(0.5 * (hi - lo))
            if nom is None or not halves:
                bands.append(Band(eye, pd, nom, None, len(halves), "no nominal plan"
                                  if nom is None else "no parameter pair completed"))
            else:
                bands.append(Band(eye, pd, nom, float(math.sqrt(sum(h * h for h in halves))),
                                  len(halves), "ok" if len(halves) == len(parameters)
                                  else "incomplete: some runs failed"))
    result = SensitivityResults(kind=kind, tone=tone, pds=pds, eyes=tuple(labels),
                                parameters=parameters, runs=tuple(runs), tornado_eye=t_eye,
                                tornado_pd=t_pd, tornado=tuple(tornado), bands=tuple(bands),
                                wall_time_s=time.perf_counter() - t_start)
    if out_dir is not None:
        files = write_sensitivity(result, out_dir, force=force, table=table)
        result = SensitivityResults(**{**result.__dict__, "files": files})
    return result


# ----------------------------------------------------------------------------- the runs

#: Lanes of one call of the batched plan program. jit compiles once per input shape (some
#: 10-20 s for this program on 2 cores), so every call has this shape: a study of any size
#: is cut into calls of LANES lanes, the last padded by repeating its first lane, and one
#: compilation serves every study (the tests' small designs and the 1,352-run default
#: alike). 64 lanes cost as much per lane as 128 or 256 (measured: ~0.4 ms per lane each)
#: and pad at most 63.
LANES = 64

#: every design of an eye perturbed in one program; its rows padded to one shape
_perturbed_designs = jax.jit(jax.vmap(perturbed_patient, in_axes=(None, 0, None, None)))
_DESIGN_ROWS = 2 * len(PARAMETER_NAMES)


@dataclass(eq=False)
class _Design:
    """One eye model with one parameter at -1/+1 SD (None: nominal), its checked pytree, its
    healthy activations (proxsuite) and the status of its runs so far."""

    eye: object
    parameter: SensitivityParameter | None
    sign: int
    pm: object = None  # PatientModel carrying the perturbed pytree
    activations: object = None
    status: str = "ok"


def _eye_designs(eye, parameters, kind, tone):
    """The designs of one eye (nominal first, then each parameter at -1 and +1 SD): the
    perturbed pytrees from one vmapped call of
    :func:`pineye.model.perturbations.perturbed_patient` (the rules of :func:`perturbed`),
    checked together (:func:`pineye.model.physical.physical_problems`, the checks of
    :func:`check_patient`), then each valid one's healthy activations (proxsuite)."""
    pm = arguments.resolve_patient(eye.path)
    designs = list(_designs(parameters))
    deltas = np.zeros((max(_DESIGN_ROWS, len(designs) - 1), len(PARAMETER_NAMES)))
    for k, (p, sign) in enumerate(designs[1:]):
        deltas[k] = one_parameter_deltas(p, sign)
    operated = OPERATED[kind]
    stacked = jax.device_get(_perturbed_designs(
        pm.patient, deltas, stepwise.MUSCLE_MASKS[operated],
        stepwise.MUSCLE_MASKS[ANTAGONIST[operated]]))
    patients = [pm.patient] + [jax.tree.map(lambda x, k=k: x[k], stacked)
                               for k in range(len(designs) - 1)]
    problems = physical_problems(stack_patients(patients))
    out = []
    for (p, sign), patient, problem in zip(designs, patients, problems):
        d = _Design(eye, p, sign)
        if problem is not None:
            d.status = f"invalid_geometry: {problem}"
        else:
            d.pm = with_patient(pm, patient)
            try:
                d.activations = stepwise.healthy_activations(d.pm, tone=tone).activations
            except (PineyeError, ValueError) as exc:
                d.status = f"activation_failed: {exc}"
        out.append(d)
    return out


def _planned_recessions(designs, pds, kind, tone, bar) -> dict:
    """(id(design), PD) -> (r* mm, force ratio, status) of every run of the designs with
    healthy activations: all of them in one stacked batch through the compiled plan program
    under vmap (:data:`pineye.surgery.planner.batched_plan_recession`: the plan's steps up
    to r*, the study's pathology, in calls of ``LANES`` lanes); a lane whose healthy or comitant QP fails its KKT test in
    JAX, or whose pathology or recession fit did not converge, is run again by the host
    pipeline (:func:`.pipeline.planned_recession`, proxsuite), which gives its status as a
    single run would."""
    muscle = arguments.KINDS[kind]
    carrier = pathological_muscle(DEFAULT_PATHOLOGY, muscle)
    mask = stepwise.MUSCLE_MASKS[muscle]
    carrier_mask = stepwise.MUSCLE_MASKS[carrier or muscle]
    sign = 1.0 if kind == "exo" else -1.0
    targets = {pd: sign * rad_from_pd(pd) for pd in pds}
    planned, host = {}, []
    runnable = [d for d in designs if d.activations is not None]
    bar.update(len(pds) * (len(designs) - len(runnable)))
    groups = {}  # pytree structure -> designs (eyes of other model options stack apart)
    for d in runnable:
        groups.setdefault(jax.tree.structure(d.pm.patient), []).append(d)
    for group in groups.values():
        stacked = jax.tree.map(np.asarray, stack_patients([d.pm.patient for d in group]))
        lanes = [(k, pd) for k in range(len(group)) for pd in pds]
        for start in range(0, len(lanes), LANES):
            chunk = lanes[start:start + LANES]
            take = np.array([k for k, _ in chunk] + [chunk[0][0]] * (LANES - len(chunk)))
            goal = np.array([targets[pd] for _, pd in chunk]
                            + [targets[chunk[0][1]]] * (LANES - len(chunk)))
            out = jax.device_get(batched_plan_recession(
                jax.tree.map(lambda x: x[take], stacked), goal, mask, carrier_mask,
                np.asarray(ratio_range_for(DEFAULT_PATHOLOGY)), float(DEFAULT_ALPHA),
                float(tone), comitant=carrier is None))
            fitted = (np.asarray(out.healthy_qp_ok)
                      & (np.asarray(out.pathology.status) == Status.CONVERGED))
            if carrier is None:
                fitted &= np.asarray(out.pathology.aux.qp_ok)
            for i, (k, pd) in enumerate(chunk):
                r_mm, why = read_recession_fit(jax.tree.map(lambda x: x[i], out.recession))
                if fitted[i] and why is None:
                    planned[id(group[k]), pd] = (r_mm, float(out.force_ratio[i]), "ok")
                else:
                    host.append((group[k], pd))
            bar.update(len(chunk))
    for d, pd in host:  # the host pipeline decides (proxsuite), as a single run
        try:
            res = planned_recession(d.pm, d.activations, kind, pd, tone=tone)
            planned[id(d), pd] = (res.recession_mm, res.force_ratio, "ok")
        except PineyeError as exc:
            planned[id(d), pd] = (None, None, f"no_plan: {exc}")
    return planned


def _with_gradients(tornado, eyes, eye_label, pd, kind, tone):
    """The tornado's bars with the implicit first-order change per SD, for either kind: the
    study and the gradient perturb the same muscles (the operated one of ``kind`` and its
    antagonist, :func:`pineye.model.perturbations.perturbed_patient`) and explain the
    deviation by the same pathology (the plans' default, as the study's runs)."""
    import dataclasses

    from ..surgery.pathology import DEFAULT_PATHOLOGY
    from ..surgery.uncertainty import recession_gradient

    eye = next(e for e in eyes if e.label == eye_label)
    try:
        g = recession_gradient(arguments.resolve_patient(eye.path), kind, pd, tone=tone,
                               pathology=DEFAULT_PATHOLOGY)
    except PineyeError:
        return tornado
    return [dataclasses.replace(b, gradient_mm=g.get(b.parameter)) for b in tornado]


# ----------------------------------------------------------------------------- output


def write_sensitivity(result: SensitivityResults, out_dir, *, force: bool = False,
                      table=None) -> dict:
    final = prepare_outputs(out_dir, FILES, force)
    with writing(out_dir, FILES, force) as paths:
        muscle = arguments.KINDS[result.kind]
        head = [f"pineye sensitivity study: {muscle} recession for "
                f"{'exotropia' if result.kind == 'exo' else 'esotropia'}, tone {result.tone:.6g}; "
                f"{result.n_runs} pipeline runs, {result.n_failed} failed",
                "each parameter to -1/+1 SD with the others nominal: "
                + "; ".join(f"{p.name} = {p.label} +-{_change_text(p, 1)[1:]} ({p.source})"
                            for p in result.parameters)]
        write_csv(paths["sensitivity_runs.csv"], tuple(SensitivityRun.__dataclass_fields__),
                  [r.__dict__ for r in result.runs], comments=head)
        write_csv(paths["sensitivity_tornado.csv"], tuple(TornadoBar.__dataclass_fields__),
                  [b.__dict__ for b in result.tornado],
                  comments=head[:1] + [f"eye {result.tornado_eye}, {result.tornado_pd:g} PD; "
                                       "deltas = r*(-/+1 SD) - r*(nominal), mm; gradient_mm = "
                                       "dr*/dtheta x 1 SD (implicit derivatives), to compare "
                                       "with the half swing (high - low) / 2"])
        write_csv(paths["sensitivity_bands.csv"], tuple(Band.__dataclass_fields__),
                  [b.__dict__ for b in result.bands],
                  comments=head[:1] + ["sd_rss_mm = sqrt(sum over parameters of ((r+ - r-)/2)^2): "
                                       "linearised 1-SD band for independent parameters"])
        plot_tornado(result, paths["sensitivity_tornado.png"])
        plot_bands(result, paths["sensitivity_bands.png"], table=table)
    return final


def plot_tornado(result: SensitivityResults, path):
    from . import figures

    fig, ax = figures.new_figure(size=(6.4, 3.8))
    bars = result.tornado
    figures.tornado(ax, [b.label for b in bars], [b.low_delta_mm for b in bars],
                    [b.high_delta_mm for b in bars],
                    xlabel="change of planned recession r* from nominal (mm)",
                    title=f"{arguments.KINDS[result.kind]} recession, eye {result.tornado_eye}, "
                          f"{result.tornado_pd:g} PD: each parameter to -/+1 SD")
    figures.save_figure(fig, path)
    return path


def plot_bands(result: SensitivityResults, path, table=None):
    from . import figures
    from .clinical import intervals, load_clinical_table

    table = load_clinical_table() if table is None else table
    wanted = [e for e in ("emmetropic", "-9 D") if e in result.eyes]
    if not wanted:
        wanted = list(dict.fromkeys((result.eyes[0], result.eyes[-1])))
    fig, ax = figures.new_figure(size=(6.4, 4.4))
    muscle = arguments.KINDS[result.kind]
    figures.clinical_band(ax, intervals(table, "unilateral recession", muscle,
                                        result.kind), label="clinical intervals")
    for k, eye in enumerate(wanted):
        c = ("tab:blue", "tab:red")[k % 2]  # not grey: the grey is the clinical zone
        rows = [b for b in result.bands if b.eye == eye and b.nominal_mm is not None]
        pd = np.array([b.pd for b in rows])
        nom = np.array([b.nominal_mm for b in rows])
        sd = np.array([b.sd_rss_mm if b.sd_rss_mm is not None else 0.0 for b in rows])
        ax.plot(pd, nom, "-", color=c, label=f"{eye}: nominal r*",
                marker="o" if len(pd) == 1 else None)
        if len(pd) > 1:
            ax.fill_between(pd, nom - sd, nom + sd, color=c, alpha=0.2,
                            label=f"{eye}: +-1 SD (root-sum-square of the six)")
        else:
            ax.errorbar(pd, nom, yerr=sd, color=c, capsize=4)
    figures.recession_axes(ax, f"{muscle} r* with univariate 1-SD bands",
                           cap_mm=default_caps_mm().get(muscle))
    ax.legend(fontsize=7, loc="upper left")
    figures.save_figure(fig, path)
    return path
