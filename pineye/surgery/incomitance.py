"""Lateral incomitance of a gaze table: the clinical measure, its threshold and its source.

The threshold and the definitions live in data/clinical_criteria.json, each with its source.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from ..errors import InputError
from ..records import Record
from ..solvers.versions import DEFAULT_LATERAL_DEG, InnervationCache, gaze_table, lateral_positions, version_angles
from .cases import Case, eyes_in_version


@lru_cache(maxsize=1)
def clinical_criteria() -> dict:
    """The clinical thresholds (data/clinical_criteria.json, each with its source)."""
    text = resources.files("pineye.data").joinpath("clinical_criteria.json").read_text()
    return json.loads(text)


def incomitance_threshold_pd() -> float:
    return float(clinical_criteria()["lateral_incomitance"]["threshold_pd"])


@dataclass(frozen=True)
class Incomitance(Record):
    """Lateral incomitance of the horizontal deviation (PD, + = exo), measured at
    ``lateral_deg`` (deg) of side gaze from the horizontal deviations ``primary_pd``,
    ``right_gaze_pd`` and ``left_gaze_pd`` of the table.

    ``right_minus_left_pd`` = H(right gaze) - H(left gaze): the definition this package
    flags (|.| > threshold). ``abduction_minus_adduction_pd`` is the same difference in the
    charted eye's terms (equal for a right eye, opposite for a left). ``primary_vs_lateral_pd``
    = the larger |H(lateral) - H(primary)| of the two lateral gazes (Lekskul 2021's
    definition), flagged separately. ``threshold_pd``: the clinical threshold
    (data/clinical_criteria.json); ``flagged``: |right_minus_left_pd| > threshold;
    ``flagged_primary_vs_lateral``: primary_vs_lateral_pd > threshold.
    """

    lateral_deg: float
    primary_pd: float
    right_gaze_pd: float
    left_gaze_pd: float
    right_minus_left_pd: float
    abduction_minus_adduction_pd: float
    primary_vs_lateral_pd: float
    threshold_pd: float
    flagged: bool
    flagged_primary_vs_lateral: bool

    def summary(self) -> str:
        flag = "INCOMITANT" if self.flagged else "comitant"
        return (f"{self.right_minus_left_pd:+.1f} PD right minus left gaze at "
                f"{self.lateral_deg:g} deg ({flag}, threshold {self.threshold_pd:g} PD); "
                f"largest primary-vs-lateral {self.primary_vs_lateral_pd:.1f} PD")


def lateral_incomitance(table, side: str = "right", lateral_deg: float | None = None
                        ) -> Incomitance:
    """Lateral incomitance from a gaze table holding the primary, right and left positions
    (at +-lateral_deg, default: the largest lateral angle in the table)."""
    rows = {r.position: r for r in table}
    missing = [p for p in ("primary", "right", "left") if p not in rows]
    if missing:
        raise InputError(f"lateral incomitance needs the gazes {', '.join(missing)}")
    right, left, primary = rows["right"], rows["left"], rows["primary"]
    lat = abs(right.gaze_horizontal_deg) if lateral_deg is None else float(lateral_deg)
    threshold = incomitance_threshold_pd()
    rml = right.horizontal_pd - left.horizontal_pd
    pvl = max(abs(right.horizontal_pd - primary.horizontal_pd),
              abs(left.horizontal_pd - primary.horizontal_pd))
    return Incomitance(
        lateral_deg=lat,
        primary_pd=primary.horizontal_pd,
        right_gaze_pd=right.horizontal_pd,
        left_gaze_pd=left.horizontal_pd,
        right_minus_left_pd=rml,
        abduction_minus_adduction_pd=rml if side == "right" else -rml,
        primary_vs_lateral_pd=pvl,
        threshold_pd=threshold,
        flagged=abs(rml) > threshold,
        flagged_primary_vs_lateral=pvl > threshold,
    )


@dataclass(frozen=True)
class IncomitanceReport(Record):
    """Lateral incomitance before and after a plan's surgery (the rounded amounts;
    :func:`pineye.incomitance_report`). ``to_dict``/``to_json``: :mod:`pineye.records`.

    Attributes: ``procedure``: the surgery, in words; ``preop``, ``postop``: the
    :class:`Incomitance` before and after it (PD; ``postop`` None without operations);
    ``definition`` and ``source``: the measure flagged and its published source
    (data/clinical_criteria.json).
    """

    procedure: str
    preop: Incomitance
    postop: Incomitance | None
    definition: str
    source: str

    def summary(self) -> str:
        text = f"pre-op {self.preop.summary()}"
        if self.postop is not None:
            text += f"; post-op ({self.procedure}) {self.postop.summary()}"
        return text

    __str__ = summary


def incomitance_for(case: Case, operations=(), procedure: str = "none",
                    lateral_deg: float = DEFAULT_LATERAL_DEG,
                    cache: InnervationCache | None = None) -> IncomitanceReport:
    cache = case.cache() if cache is None else cache
    side = case.patient_eye.model.side
    positions = lateral_positions(lateral_deg)
    pre = lateral_incomitance(gaze_table(version_angles(positions, eyes_in_version(case), cache)),
                              side)
    post = None
    if operations:
        post = lateral_incomitance(
            gaze_table(version_angles(positions, eyes_in_version(case, operations), cache)), side)
    crit = clinical_criteria()["lateral_incomitance"]
    return IncomitanceReport(procedure, pre, post, crit["definition"], crit["source"])
