"""The results of a plan and of a what-if: :class:`Deviation`, :class:`StepInfo`,
:class:`MuscleDose`, :class:`PlanResult` (the family of the three plan entry points' results),
:class:`Plan`, :class:`Simulation`.

Plain frozen dataclasses (clinical units at the edge: mm of sclera, PD, deg, as each field's
name says), serialised by :class:`pineye.records.Record` (``to_dict``/``to_json``). They are
computed by :mod:`pineye.surgery.planning` (:func:`~pineye.surgery.planning.plan`,
:func:`~pineye.surgery.planning.simulate`) and read by every layer above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..records import Record
from ..units import pd_from_rad
from .pathology import DEFAULT_PATHOLOGY


@dataclass(frozen=True)
class Deviation(Record):
    """A gaze deviation in clinical units: + horizontal = exo (abducted), + vertical = hyper
    (elevated), + torsion = excyclo (extorted).

    Attributes: ``horizontal_pd`` (prism dioptres, 100 tan of the angle), ``vertical_pd``
    (PD), ``torsion_deg`` (degrees).
    """

    horizontal_pd: float
    vertical_pd: float
    torsion_deg: float

    @classmethod
    def from_angles(cls, angles_rad) -> "Deviation":
        h, v, t = (float(x) for x in np.asarray(angles_rad))
        return cls(float(pd_from_rad(h)), float(pd_from_rad(v)), math.degrees(t))


@dataclass(frozen=True)
class StepInfo(Record):
    """One step of a computation (a plan, a batch, an uncertainty run, the gradient-free
    baseline): the one record of a step's work and time, carried by every result as
    ``steps``: step name -> StepInfo.

    Attributes: ``iterations``: the step's solver iterations (None where the step has no
    single count: a batch's steps, whose per-patient counts are the batch's own fields, and
    the steps of an uncertainty run); ``wall_time_s``: the step's wall time (s; None where
    the step ran inside one compiled program, whose time is the program's step)."""

    iterations: int | None
    wall_time_s: float | None

    @classmethod
    def timed(cls, seconds: dict) -> dict[str, "StepInfo"]:
        """step name -> wall time (s) as step name -> StepInfo without an iteration count."""
        return {k: cls(None, float(v)) for k, v in seconds.items()}


def total_time_s(steps: dict) -> float:
    """The sum of the steps' wall times (s; a step timed inside a program counts 0)."""
    return float(sum(s.wall_time_s or 0.0 for s in steps.values()))


@dataclass(frozen=True)
class MuscleDose(Record):
    """One operated muscle of a plan (mm): ``eye`` ("patient" or "fellow") and its ``side``
    ("right"/"left"), ``muscle``, ``action`` ("recession" or "resection"). ``exact_mm`` is
    what the model solves for, ``rounded_mm`` the 0.5 mm grid amount (never beyond the cap)
    that the post-operative outputs use; ``chord_mm`` is the caliper chord of a recession
    (None for a resection); ``cap_mm``: the safety cap; ``exceeds_cap``: exact_mm > cap."""

    eye: str
    side: str
    muscle: str
    action: str
    exact_mm: float
    rounded_mm: float
    chord_mm: float | None
    cap_mm: float
    exceeds_cap: bool


#: The names every plan result carries (field or property), one name per idea: the
#: interface of :class:`PlanResult`.
PLAN_RESULT_NAMES = ("patient", "side", "kind", "deviation_pd", "pulleys", "doses", "residual",
                     "rounded_residual", "exceeds_cap", "residual_at_cap", "advice",
                     "wall_time_s", "pathology", "force_law", "objective", "paths", "alpha",
                     "tone", "options")


class PlanResult(Record):
    """The family of plan results: :class:`Plan` (:func:`pineye.plan`),
    :class:`~pineye.surgery.procedures.ProcedurePlan` (:func:`pineye.plan_procedure`) and
    :class:`~pineye.surgery.fit.MeasuredPlan` (:func:`pineye.plan_measured`). Each carries,
    as a field or a property, with one name each (``PLAN_RESULT_NAMES``):

    - ``patient`` (file or bundled eye's name), ``side``, ``kind`` ("exo"/"eso"),
      ``deviation_pd`` (the primary-gaze deviation planned for, PD), ``pulleys``;
    - ``doses``: one :class:`MuscleDose` per operated muscle (exact and 0.5 mm grid amounts,
      chord and cap, mm; a :class:`Plan`'s one recession, its chord that of the exact
      recession as ``recession_chord_mm``);
    - ``residual`` and ``rounded_residual``: the primary-gaze :class:`Deviation` the exact
      and the grid doses leave; ``exceeds_cap``: a dose beyond its cap;
      ``residual_at_cap``: the deviation left at the cap(s) (None within them);
    - ``advice`` (one sentence), ``wall_time_s`` (s);
    - the model: ``pathology``, ``force_law``, ``objective``, ``paths``, ``alpha``
      (dimensionless), ``tone`` (activation), and ``options``, the
      :class:`~pineye.options.ModelOptions` that reproduce the plan's model (the tone as
      recorded; the QP solver where the result records it, else the default).

    The JSON of each (``to_dict``) is its own fields (:mod:`pineye.records`); ``options``
    and a Plan's ``doses`` are derived in memory and not written.
    """

    __slots__ = ()

    @property
    def options(self):
        """The :class:`~pineye.options.ModelOptions` of this plan's model (class docstring)."""
        from ..options import ModelOptions

        solver = getattr(self, "qp_solver", None)
        return ModelOptions(pulleys=self.pulleys, pathology=self.pathology,
                            force_law=self.force_law or None, objective=self.objective or None,
                            paths=self.paths or None, tone=self.tone, alpha=self.alpha,
                            **({"solver": solver} if solver else {}))


@dataclass(frozen=True)
class Plan(PlanResult):
    """A one-muscle recession plan (:func:`plan`, :func:`pineye.plan_measured`): the eye, the
    pathology that explains its deviation, the recession that corrects it, and what it
    leaves. Clinical units (mm of sclera, PD, deg) as the names say; forces in N, torques in
    N·m. ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes:

    - ``patient``: the patient file (path) or the bundled eye's name; ``side``: "right" or
      "left"; ``kind``: "exo" or "eso"; ``muscle``: the recessed muscle (LR for exo, MR for
      eso); ``deviation_pd``: the primary-gaze deviation planned for (PD, > 0);
      ``pulleys``: "active" or "fixed".
    - ``healthy_activations``: muscle -> activation in [0, 1] holding primary gaze in the
      healthy eye (order MUSCLES); ``activation_residual_torque_nm``: the torque that QP
      leaves (3 components, N·m); ``activation_kkt_residual``: its KKT residual
      (dimensionless); ``qp_solver``, ``alpha`` (QP regularisation, dimensionless), ``tone``
      (planning tone, activation) and ``tone_source`` (where the tone came from).
    - ``force_ratio``: the fitted multiple of ``pathology_muscle``'s nominal F_max (1.0 for
      a comitant pathology); ``fitted_f_max_n``: that muscle's F_max after the fit (N).
    - ``recession_mm``: the exact recession r* zeroing the primary-gaze deviation (mm of
      sclera, along the globe); ``recession_chord_mm``: the straight distance the insertion
      moves (mm); ``rounded_recession_mm``: r* on the 0.5 mm surgical grid, within the cap
      (mm); ``residual`` and ``rounded_residual``: the :class:`Deviation` the exact and the
      rounded recession leave; ``cap_mm``: the safety cap (mm); ``exceeds_cap``: r* >
      cap; ``residual_at_cap``: the deviation left at the cap (None within it);
      ``advice``: the plan in one sentence.
    - ``steps``: step name -> :class:`StepInfo` (its iterations and wall time, s);
      ``wall_time_s``: the whole plan (s).
    - ``pathology``: "comitant", "overacting" or "paretic"
      (:mod:`pineye.surgery.pathology`); ``pathology_muscle``: the muscle whose F_max is
      scaled (None: comitant); ``innervation_offset_deg`` and
      ``innervation_vertical_offset_deg``: the comitant command's abduction (exo +) and
      elevation (hyper +) offsets (deg; 0 otherwise; the vertical one is fitted only from a
      measured field); ``patient_activations``: muscle -> the command the patient's eye
      receives in primary gaze once aligned (activation); ``preop_activations``: the
      command it receives before surgery (comitant: the horizontal recti's for primary gaze
      + offset, the cyclovertical muscles' for its own position, :mod:`pineye.model.innervation`;
      a strength pathology: the same as ``patient_activations``).
    - ``force_law``, ``objective``, ``paths``: the model's muscle force law, activation
      objective and muscle paths (:mod:`pineye.model.forcelaw`, ``objective``, ``paths``).
    """

    patient: str
    side: str
    kind: str
    muscle: str
    deviation_pd: float
    pulleys: str
    healthy_activations: dict[str, float]
    activation_residual_torque_nm: list[float]
    activation_kkt_residual: float
    qp_solver: str
    alpha: float
    tone: float
    tone_source: str
    force_ratio: float
    fitted_f_max_n: float
    recession_mm: float
    recession_chord_mm: float
    rounded_recession_mm: float
    rounded_residual: Deviation
    residual: Deviation
    cap_mm: float
    exceeds_cap: bool
    residual_at_cap: Deviation | None
    advice: str
    steps: dict[str, StepInfo] = field(default_factory=dict)
    wall_time_s: float = 0.0
    pathology: str = DEFAULT_PATHOLOGY
    pathology_muscle: str | None = None
    innervation_offset_deg: float = 0.0
    patient_activations: dict[str, float] = field(default_factory=dict)
    force_law: str = ""
    innervation_vertical_offset_deg: float = 0.0
    objective: str = ""
    paths: str = ""
    preop_activations: dict[str, float] = field(default_factory=dict)

    @property
    def doses(self) -> tuple["MuscleDose", ...]:
        """The plan's one recession as a :class:`MuscleDose` (the family's ``doses``,
        :class:`PlanResult`; its chord is that of the exact recession)."""
        return (MuscleDose("patient", self.side, self.muscle, "recession", self.recession_mm,
                           self.rounded_recession_mm, self.recession_chord_mm, self.cap_mm,
                           self.exceeds_cap),)


@dataclass(frozen=True)
class Simulation(Record):
    """What a given recession leaves (:func:`simulate`) in the eye whose pathology explains
    ``deviation_pd``. ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes: ``patient``, ``kind``, ``muscle`` (as in :class:`Plan`); ``deviation_pd``:
    the measured primary deviation (PD); ``recession_mm``: the recession simulated (mm of
    sclera); ``recession_chord_mm``: the insertion's straight displacement (mm);
    ``force_ratio``: the fitted F_max multiple (1.0 comitant); ``before`` and ``after``: the
    primary-gaze :class:`Deviation` of the unoperated and the operated eye; ``cap_mm``: the
    safety cap (mm); ``exceeds_cap``: always False (a recession beyond the cap is refused);
    ``pathology``, ``pathology_muscle``, ``innervation_offset_deg`` (deg, exo +),
    ``force_law``, ``objective``, ``paths``: as in :class:`Plan`.
    """

    patient: str
    kind: str
    muscle: str
    deviation_pd: float
    recession_mm: float
    recession_chord_mm: float
    force_ratio: float
    before: Deviation
    after: Deviation
    cap_mm: float
    exceeds_cap: bool
    pathology: str = DEFAULT_PATHOLOGY
    pathology_muscle: str | None = None
    innervation_offset_deg: float = 0.0
    force_law: str = ""
    objective: str = ""
    paths: str = ""
