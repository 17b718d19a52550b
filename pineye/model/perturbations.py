r"""Perturbations of a patient: the anatomical spread the sensitivity study, the virtual
cohorts and the dose-under-uncertainty draws sample, with one set of rules.

The parameters and their SDs, sources and how each is applied are in
``data/sensitivity_parameters.csv`` (mm or relative). A perturbation vector ``deltas`` (6,)
holds them in the order of :data:`PARAMETER_NAMES`, in SI (relative changes as fractions,
displacements in m):

* ``eye_size``: semi-axes and insertions scaled about the globe's geometric centre c by
  (1 + delta): :math:`I' = c + (1 + \delta)(I - c)` (c, the centre of rotation's offset,
  unchanged);
* ``lr_insertion_ap``: the operated muscle's insertion moved delta (m) along the sclera on its
  recession path (+ posterior; the LR for exotropia, the MR for esotropia: the name says LR
  because the sensitivity design, with the SD of Apt 1980, is one for exotropia);
* ``lr_pulley_vertical``: the operated muscle's pulley moved delta (m) up;
* ``tendon_slack``: the operated muscle's tendon slack length times (1 + delta);
* ``passive_force``: every muscle's passive force scale times (1 + delta);
* ``antagonist_f_max``: the antagonist's maximal force times (1 + delta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import jax.numpy as jnp
import numpy as np

from ..datafiles import commented_csv_rows
from ..errors import InputError
from ..units import MM
from .patient import MUSCLES, Patient
from .insertions import recessed

PARAMETER_FILE = "sensitivity_parameters.csv"
PARAMETER_NAMES = ("eye_size", "lr_insertion_ap", "lr_pulley_vertical", "tendon_slack",
                   "passive_force", "antagonist_f_max")
OPERATED = {"exo": "LR", "eso": "MR"}
ANTAGONIST = {"LR": "MR", "MR": "LR"}


@dataclass(frozen=True)
class SensitivityParameter:
    name: str
    label: str
    sd: float
    sd_unit: str
    reference_nominal: str
    source: str
    applied_as: str


def load_parameters(path=None) -> tuple[SensitivityParameter, ...]:
    """The six parameters and their SDs (``data/sensitivity_parameters.csv`` by default)."""
    if path is None:
        text = resources.files("pineye.data").joinpath(PARAMETER_FILE).read_text()
        where = f"bundled {PARAMETER_FILE}"
    else:
        from ..inputs import read_user_file

        text, where = read_user_file(path, "sensitivity parameter file"), str(path)
    out = []
    for raw in commented_csv_rows(text):
        name = (raw.get("name") or "").strip()
        if not isinstance(name, str) or name not in PARAMETER_NAMES:
            raise InputError(f"{where}: unknown sensitivity parameter {name!r}; known: "
                             f"{', '.join(PARAMETER_NAMES)}")
        try:
            sd = float(raw["sd"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{where}: parameter {name}: sd {raw.get('sd')!r} is not a "
                             "number") from None
        unit = (raw.get("sd_unit") or "").strip()
        if not (math.isfinite(sd) and sd > 0) or unit not in ("relative", "mm"):
            raise InputError(f"{where}: parameter {name}: sd must be > 0 with sd_unit "
                             "'relative' or 'mm'")
        if unit == "relative" and sd >= 1:
            raise InputError(f"{where}: parameter {name}: a relative sd must be below 1")
        out.append(SensitivityParameter(name, raw.get("label", name).strip(), sd, unit,
                                        raw.get("reference_nominal", "").strip(),
                                        raw.get("source", "").strip(),
                                        raw.get("applied_as", "").strip()))
    names = [p.name for p in out]
    if sorted(names) != sorted(PARAMETER_NAMES):
        raise InputError(f"{where}: needs each of {', '.join(PARAMETER_NAMES)} once, got "
                         f"{', '.join(names) or 'none'}")
    return tuple(out)


@lru_cache(maxsize=1)
def default_sd() -> dict[str, float]:
    """One SD of each parameter in SI: relative ones as fractions, displacements in m."""
    return {p.name: (p.sd * MM if p.sd_unit == "mm" else p.sd) for p in load_parameters()}


def perturbed_patient(patient: Patient, deltas, operated_mask, antagonist_mask) -> Patient:
    """The patient with the perturbations ``deltas`` (6,) applied, in the order of
    ``PARAMETER_NAMES`` (relative changes as fractions, displacements in m), applied to the
    operated muscle (``operated_mask``) and its antagonist (``antagonist_mask``), all at
    once. Pure JAX (vmap over ``deltas``). The one set of rules: the sensitivity study and
    the virtual cohorts both perturb through it."""
    size, insertion_ap, pulley_y, slack, passive, antagonist = (deltas[k] for k in range(6))
    scale = 1.0 + size
    c = patient.globe_centre
    p = patient.replace(semi_axes=patient.semi_axes * scale,
                        insertion=c + (patient.insertion - c) * scale,
                        anchor_offset=patient.anchor_offset * scale)
    p = recessed(p, operated_mask, insertion_ap)  # + = posterior along the (scaled) sclera
    return p.replace(
        pulley=p.pulley.at[:, 1].add(operated_mask * pulley_y),
        tendon_slack_length=p.tendon_slack_length * (1.0 + slack * operated_mask),
        passive_scale=p.passive_scale * (1.0 + passive),
        f_max=p.f_max * (1.0 + antagonist * antagonist_mask),
    )


def perturbed(patient: Patient, parameter: SensitivityParameter, sign: int,
              kind: str = "exo") -> Patient:
    """The patient with one parameter at ``sign`` (-1 or +1) SD and the others nominal."""
    if not isinstance(kind, str) or kind not in OPERATED:
        raise InputError(f"kind must be 'exo' or 'eso', got {kind!r}")
    operated = OPERATED[kind]
    eye = jnp.eye(len(MUSCLES))
    return perturbed_patient(patient, jnp.asarray(one_parameter_deltas(parameter, sign)),
                             eye[MUSCLES.index(operated)],
                             eye[MUSCLES.index(ANTAGONIST[operated])])


def one_parameter_deltas(parameter: SensitivityParameter, sign: int) -> np.ndarray:
    """The (6,) ``deltas`` of :func:`perturbed_patient` (order ``PARAMETER_NAMES``, SI:
    fractions and m) with ``parameter`` at ``sign`` SD and the others 0."""
    if parameter.name not in PARAMETER_NAMES:
        raise InputError(f"unknown sensitivity parameter {parameter.name!r}")
    deltas = np.zeros(len(PARAMETER_NAMES))
    deltas[PARAMETER_NAMES.index(parameter.name)] = float(sign) * (
        parameter.sd * MM if parameter.sd_unit == "mm" else parameter.sd)
    return deltas
