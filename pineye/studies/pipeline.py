"""The three planning steps, reused by the studies without the rest of :func:`plan`.

``planned_recession`` runs exactly what :func:`pineye.planning.plan` runs to get r* (the
jitted module-level steps of :mod:`pineye.planning`: healthy activations -> pathology fit ->
recession fit) and nothing else (no rounding, no residual simulations), with the results of
``plan``: the reference of the sensitivity study's batched runs, and its fallback for a run
the compiled program does not answer.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

from ..solvers.activation import DEFAULT_ALPHA
from ..surgery import arguments, calibrations, stepwise
from ..surgery.pathology import DEFAULT_PATHOLOGY
from ..errors import PineyeError


class PipelineResult(NamedTuple):
    recession_mm: float  # r*, mm of sclera (unrounded, not capped)
    force_ratio: float  # fitted F_max ratio of the operated muscle


def with_patient(pm, patient):
    """The PatientModel ``pm`` carrying another pytree (e.g. a perturbed copy). Only the
    pytree enters the numerical steps; the Pinocchio model and spec stay those of ``pm``."""
    return dataclasses.replace(pm, patient=patient)


def planned_recession(pm, activations, kind: str, deviation_pd: float, *,
                      pathology: str = DEFAULT_PATHOLOGY, tone: float | None = None,
                      alpha: float = DEFAULT_ALPHA, solver: str = "proxsuite") -> PipelineResult:
    """r* for ``deviation_pd`` PD of ``kind`` with given healthy activations (see module
    docstring); ``pathology`` as in :func:`pineye.planning.plan` (the comitant command is
    the QP at ``tone``, default the shipped one: give the tone the activations were solved
    at). Raises PineyeError when no pathology or no recession exists."""
    muscle = arguments.check_pathology_input(deviation_pd, kind, None)
    tone = calibrations.default_tone() if tone is None else float(tone)
    path = stepwise.explain_deviation(pm, activations, muscle, kind, float(deviation_pd),
                                      pathology, alpha=alpha, tone=tone, solver=solver)
    _, r_mm = stepwise.fit_planned_recession(pm, path.activations, stepwise.MUSCLE_MASKS[muscle],
                                             path.force_ratio, muscle, float(deviation_pd),
                                             path.pathology_mask)
    return PipelineResult(r_mm, float(path.force_ratio))
