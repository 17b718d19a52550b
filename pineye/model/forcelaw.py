r"""The muscle force law, a choice: Hill/Millard or length-tension-innervation (LTI).

Both laws give the tension of muscle i (N) at path length L and activation a, and both are
affine in a wherever the muscle is taut (the activation QP relies on that):

* ``"hill"`` (the seed paper's, UPAT/Millard 2012): with :math:`l = (L - l_T)/l_{opt}`,
  :math:`T = F_{max}\,(f_A(l)\,a + s_P f_P(l))` (:mod:`pineye.model.muscle`). Its active
  curve is narrow (zero at 0.55 l_opt) and the recti sit at 0.87-0.88 l_opt in primary gaze.
* ``"lti"`` (of the Robinson/Collins kind): tension linear in length with one slope K for
  every innervation, shifted by innervation (the "parallel lines" of Collins 1975 and
  Simonsz 1986),

  .. math:: T = \sigma\big(F_{max}(f_A(l_p)\,a + s_P f_P(l_p)) + K\,(L - L_p)\big),

  :math:`L_p` the muscle's primary-gaze path length of the unoperated eye (pulleys at rest,
  on the patient's path choice, straight or wrapped: :mod:`pineye.model.paths`;
  stored as the fibre length :math:`l_p`, so that a resection, :math:`l_T \to l_T - s`,
  stretches the muscle by s), :math:`\sigma(x) = w\log(1 + e^{x/w})` a smooth clamp (a
  muscle cannot push; width ``clamp_width_n``). At :math:`L = L_p` it equals the Hill tension
  of the same muscle: the two laws agree in primary gaze and differ in how tension changes
  with length. K and its derivation from Simonsz's stiffness are in
  ``pineye/data/force_law_lti.json``.

The law is part of the patient pytree (:class:`ForceLaw`, a weight w: 0 Hill, 1 LTI), so
switching laws re-traces nothing: one compiled plant serves both.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np

from ..arrays import device_array

from ..errors import InputError

from ..choices import DEFAULT_FORCE_LAW, FORCE_LAWS  # noqa: E402  ("lti", "hill"); "lti"
LTI_FILE = "force_law_lti.json"


@lru_cache(maxsize=1)
def lti_parameters() -> dict:
    """The LTI law's parameters and their sources (pineye/data/force_law_lti.json)."""
    return json.loads(resources.files("pineye.data").joinpath(LTI_FILE).read_text())


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ForceLaw:
    """Which law (``lti_weight`` 0 = Hill, 1 = LTI) and the LTI law's parameters (SI)."""

    lti_weight: jax.Array  # ()
    reference_fibre_length: jax.Array  # (6,) l_p: primary-gaze fibre length / l_opt (straight)
    stiffness: jax.Array  # (6,) K (N/m)
    clamp_width: jax.Array  # () N
    # (6,) l_p on wrapped paths; None until the patient's paths are first switched to
    # wrapped (pineye.model.paths.with_paths computes it then)
    wrapped_reference_fibre_length: jax.Array | None

    @property
    def name(self) -> str:
        return "lti" if float(self.lti_weight) >= 0.5 else "hill"


def check_force_law(name) -> str:
    if not isinstance(name, str) or name not in FORCE_LAWS:
        raise InputError(f"force law must be one of {', '.join(FORCE_LAWS)}, got {name!r}")
    return name


def make_force_law(name: str, reference_fibre_length,
                   wrapped_reference_fibre_length=None) -> ForceLaw:
    """The law ``name`` for muscles whose primary-gaze fibre lengths are given (6,), on
    straight paths and on wrapped paths (None: not computed yet;
    :func:`pineye.model.paths.with_paths` computes it when it is needed)."""
    check_force_law(name)
    p = lti_parameters()
    ref = device_array(reference_fibre_length)
    wrapped = (None if wrapped_reference_fibre_length is None
               else device_array(wrapped_reference_fibre_length))
    return ForceLaw(device_array(1.0 if name == "lti" else 0.0), ref,
                    device_array(np.full(ref.shape, float(p["stiffness_n_per_m"]))),
                    device_array(float(p["clamp_width_n"])), wrapped)


def with_force_law(patient, name: str):
    """The patient with its force law switched to ``name`` (same pytree structure)."""
    check_force_law(name)
    return patient.replace(law=dataclasses.replace(
        patient.law, lti_weight=device_array(1.0 if name == "lti" else 0.0)))


def force_law_name(patient) -> str:
    return patient.law.name


def reference_fibre_length(patient):
    """l_p (6,): the primary-gaze fibre length / l_opt on the patient's paths
    (``Patient.paths``, a static field: "straight" or "wrapped")."""
    law = patient.law
    if patient.paths != "wrapped":
        return law.reference_fibre_length
    if law.wrapped_reference_fibre_length is None:
        raise InputError("this patient's force law has no reference on wrapped paths: switch "
                         "its paths with pineye.model.paths.with_paths (which computes it), "
                         "not by replacing the field")
    return law.wrapped_reference_fibre_length


def soft_clamp(x, width):
    """w log(1 + exp(x / w)): >= 0, C-infinity, equal to x (to exp(-x/w)) when x >> w."""
    return width * jnp.logaddexp(0.0, x / width)


def tension_terms(patient, l_norm, f_active, f_passive):
    """(gain, offset, tension_of) of each muscle: the tension is
    ``tension_of(a) = clamp(gain * a + offset)`` (N), clamp the identity for the Hill law.

    ``gain`` (N per unit activation) and ``offset`` (N) are what the activation QP uses
    (exact wherever the muscle is taut)."""
    law = patient.law
    w = law.lti_weight
    ref = reference_fibre_length(patient)
    f_a_ref = patient.curves.active(ref)
    f_p_ref = patient.curves.passive(ref)
    stretch_m = (l_norm - ref) * patient.optimal_fibre_length
    gain = patient.f_max * ((1.0 - w) * f_active + w * f_a_ref)
    offset = ((1.0 - w) * patient.f_max * patient.passive_scale * f_passive
              + w * (patient.f_max * patient.passive_scale * f_p_ref + law.stiffness * stretch_m))

    def tension_of(a):
        lin = gain * a + offset
        return (1.0 - w) * lin + w * soft_clamp(lin, law.clamp_width)

    return gain, offset, tension_of
