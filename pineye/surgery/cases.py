"""Cases: a patient's deviation as the model explains it (the pathological eye or eyes, each
with its fitted force ratio and its healthy activations), ready for the version gazes.

A case is what the nine-gaze table, the Hess chart, the incomitance report and the
two-muscle procedures are computed for; :func:`eyes_in_version` adds the operations.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..model.innervation import DEFAULT_COMMAND_RULE
from ..model.patient import MUSCLES, Patient, PatientModel
from ..solvers.activation import DEFAULT_ALPHA
from ..solvers.versions import EyeInVersion, InnervationCache
from .kernels import jit_with_force_ratio
from .operations import operated_patient
from .pathology import DEFAULT_PATHOLOGY
from .arguments import check_pathology_input, resolve_patient
from .calibrations import default_tone
from .stepwise import MUSCLE_MASKS, explain_deviation, healthy_activations


@dataclass(frozen=True)
class EyeCase:
    """One eye's pathology, explaining ``share_pd`` of the deviation (the whole deviation for
    a unilateral case): ``force_ratio`` of ``pathology_muscle`` (overacting: the operated
    ``muscle``; paretic: its antagonist), or, comitant, the command of gaze +
    ``offset_deg`` of abduction (:mod:`pineye.surgery.pathology`). ``primary_activations``
    is the command the eye receives in primary gaze."""

    role: str  # "patient" or "fellow"
    model: PatientModel
    muscle: str
    force_ratio: float
    share_pd: float
    primary_activations: np.ndarray
    pathology: str = DEFAULT_PATHOLOGY
    pathology_muscle: str | None = None
    offset_deg: float = 0.0
    vertical_offset_deg: float = 0.0  # comitant: elevation offset of the command (hyper +)

    @property
    def mask(self):
        return MUSCLE_MASKS[self.pathology_muscle or self.muscle]

    @property
    def healthy(self) -> Patient:
        return self.model.patient

    def pathological(self) -> Patient:
        if self.pathology == "comitant":
            return self.model.patient
        return jit_with_force_ratio(self.model.patient, self.mask, jnp.asarray(self.force_ratio))


@dataclass(frozen=True)
class Case:
    """A patient's deviation as the model explains it: the pathological eye(s); a fellow
    eye not listed is healthy (it fixes on target)."""

    kind: str
    deviation_pd: float
    eyes: tuple[EyeCase, ...]
    alpha: float
    tone: float
    solver: str

    @property
    def patient_eye(self) -> EyeCase:
        return next(e for e in self.eyes if e.role == "patient")

    def cache(self) -> InnervationCache:
        return InnervationCache(self.alpha, self.tone, self.solver)


def patient_label(pm: PatientModel) -> str:
    return pm.name if pm.path is None else str(pm.path)


def fit_eye(pm: PatientModel, role: str, kind: str, muscle: str, share_pd: float, *,
            alpha: float, tone: float, solver: str,
            pathology: str = DEFAULT_PATHOLOGY) -> EyeCase:
    """Explain one eye's share of the deviation by ``pathology`` (planning's fit)."""
    act = healthy_activations(pm, alpha=alpha, tone=tone, solver=solver)
    path = explain_deviation(pm, act.activations, muscle, kind, share_pd, pathology,
                             alpha=alpha, tone=tone, solver=solver)
    return EyeCase(role, pm, muscle, path.force_ratio, float(share_pd),
                   np.asarray(path.activations), pathology, path.muscle,
                   float(np.degrees(path.offset_rad)),
                   float(np.degrees(path.vertical_offset_rad)))


def unilateral_case(deviation_pd: float, kind: str = "exo", *, muscle: str | None = None,
                    patient=None, pulleys: str = "active", alpha: float = DEFAULT_ALPHA,
                    tone: float | None = None, solver: str = "proxsuite",
                    pathology: str = DEFAULT_PATHOLOGY, force_law: str | None = None,
                    objective: str | None = None,
                    paths: str | None = None) -> Case:
    """The planning case: the whole deviation in the patient's eye, the fellow eye healthy."""
    from .arguments import check_solver_input

    alpha, tone, solver = check_solver_input(alpha, tone, solver)
    muscle = check_pathology_input(deviation_pd, kind, muscle)
    pm = resolve_patient(patient, pulleys, force_law, objective, paths)
    eye = fit_eye(pm, "patient", kind, muscle, float(deviation_pd), alpha=alpha, tone=tone,
                  solver=solver, pathology=pathology)
    return Case(kind, float(deviation_pd), (eye,), float(alpha), tone, solver)


def case_from_plan(plan, patient=None) -> Case:
    """The case a results.Plan was computed for, without refitting (its force ratio).
    ``patient`` overrides the plan's patient (needed when the plan was made from an
    in-memory PatientModel rather than a file)."""
    pm = resolve_patient(plan.patient if patient is None else patient, plan.pulleys,
                         plan.force_law or None, plan.objective or None,
                         plan.paths or None)
    acts = plan.patient_activations or plan.healthy_activations
    acts = np.array([acts[m] for m in MUSCLES])
    eye = EyeCase("patient", pm, plan.muscle, float(plan.force_ratio), float(plan.deviation_pd),
                  acts, plan.pathology, plan.pathology_muscle, plan.innervation_offset_deg,
                  plan.innervation_vertical_offset_deg)
    return Case(plan.kind, float(plan.deviation_pd), (eye,), float(plan.alpha),
                float(plan.tone), plan.qp_solver)


def eyes_in_version(case: Case, operations=()) -> list[EyeInVersion]:
    """The case's eyes (pathology plus the given operations) ready for version_angles."""
    # Head-referenced gaze h is the patient eye's abduction times its side sign; the fellow
    # is the other eye (whichever side its model file describes: mirror images have the
    # same clinical-sign numbers), so it abducts by -side * h.
    side = 1.0 if case.patient_eye.model.side == "right" else -1.0
    out = []
    for e in case.eyes:
        ops = [op for op in operations if op.eye == e.role]
        head_sign = side if e.role == "patient" else -side
        # the cyclovertical share of the eye's own position is the comitant command's
        # (pineye.model.innervation); a strength pathology keeps the gaze's whole command
        rule = DEFAULT_COMMAND_RULE if e.pathology == "comitant" else "gaze"
        out.append(EyeInVersion(operated_patient(e.pathological(), ops), e.healthy, head_sign,
                                e.role, e.offset_deg,
                                vertical_offset_deg=e.vertical_offset_deg, command_rule=rule))
    return out
