r"""The activation objective, a choice: the tone target of the activation QP.

The activations holding a gaze R solve (:mod:`pineye.solvers.activation`)

.. math:: a^* = \arg\min_{0 \le a \le 1}\; \| s(A a + b) \|^2 + \alpha \|a - a_t(R)\|^2,

and the objectives differ only in the target :math:`a_t(R)` (dimensionless activations):

* ``"activation"`` (the shipped one): a uniform tone, :math:`a_t = t\,\mathbf 1`. Every
  muscle's activation is the least-squares change from t that holds the gaze; the change
  is reciprocal (agonist up, antagonist down by about as much), so the antagonist reaches 0
  wherever the reciprocal change exceeds t (Hill law, t = 0.2: LR 0.012 at 30 deg of
  adduction, 0 at 40; LTI law, t = 0.1: MR 0.003 at 25 deg of abduction, 0 at 30; LTI law
  at the calibrated t = 0.20: still 0.11-0.14 at 25 deg, 0.02-0.03 at 50 deg).
* ``"recruitment"``: the population drive of a muscle whose motoneurons fire linearly in
  eye position above recruitment thresholds spread over the whole oculomotor range
  (abducens and oculomotor units, Robinson 1970 J Neurophysiol 33:393; Fuchs & Luschei 1970
  J Neurophysiol 33:382). A unit with threshold :math:`\theta_j` fires
  :math:`k(\theta - \theta_j)_+`; with thresholds uniform on :math:`[-\Theta, \Theta]` the
  population drive is, normalised to the tone t in primary gaze,

  .. math:: a_{t,i} = t\,\rho(\theta_i / \Theta),\quad
            \rho(x) = \begin{cases} 0 & x < -1 \\ (1 + x)^2 & |x| \le 1 \\ 4x & x > 1
            \end{cases}

  (C1; every unit is recruited beyond :math:`\Theta`, so the drive is linear there).
  :math:`\theta_i = u_i \cdot q` (rad) is the eye's rotation into muscle i's field: q the
  head-frame rotation vector of R, :math:`u_i` the unit torque direction of muscle i in
  primary gaze. The antagonist's drive falls as :math:`(1 - |\theta|/\Theta)^2`: graded,
  and zero only at the end of the range. :math:`\Theta` = 50 deg, the horizontal range over
  which Collins 1975/1981 measured human rectus tensions (the range the thresholds are
  spread over; not fitted). In primary gaze :math:`\rho(0) = 1`: both objectives give the
  same primary-gaze activations, so the calibrated tone of the shipped objective carries
  over to the primary-gaze plan, and only eccentric commands (versions, the comitant
  command for gaze + deviation) differ.

  The torque balance fixes the agonist-antagonist difference; the target only chooses the
  co-contraction. Its reciprocal slope :math:`4t/\Theta` per rad exceeds what the plant
  needs at a tone of ~0.2 (the QP then projects the excess onto co-contraction: both recti's
  tensions rise with eccentricity, and the antagonist's activation rises again by < 0.01
  beyond 15 deg out of its field), whereas at t = 0.1 the antagonist falls monotonically.

The objective is part of the patient pytree (:class:`ActivationObjective`, a weight w: 0
activation, 1 recruitment), as the force law is, so one compiled QP assembly serves both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..errors import InputError
from ..arrays import device_array
from .rotations import log_so3

from ..choices import OBJECTIVES  # noqa: E402  ("activation", "recruitment")
DEFAULT_OBJECTIVE = "activation"
#: Theta (rad): the half-range over which recruitment thresholds are spread (50 deg).
RECRUITMENT_RANGE_RAD = math.radians(50.0)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ActivationObjective:
    """Which tone target (``recruitment_weight`` 0 = uniform, 1 = recruitment) and Theta (rad)."""

    recruitment_weight: jax.Array  # ()
    recruitment_range: jax.Array  # () rad

    @property
    def name(self) -> str:
        return "recruitment" if float(self.recruitment_weight) >= 0.5 else "activation"


def check_objective(name) -> str:
    if not isinstance(name, str) or name not in OBJECTIVES:
        raise InputError(f"activation objective must be one of {', '.join(OBJECTIVES)}, "
                         f"got {name!r}")
    return name


def make_objective(name: str = DEFAULT_OBJECTIVE) -> ActivationObjective:
    check_objective(name)
    return ActivationObjective(device_array(1.0 if name == "recruitment" else 0.0),
                               device_array(RECRUITMENT_RANGE_RAD))


def with_objective(patient, name: str):
    """The patient with its activation objective switched to ``name`` (same pytree)."""
    return patient.replace(objective=make_objective(name))


def objective_name(patient) -> str:
    return patient.objective.name


def recruitment_drive(x):
    """rho(x): the population drive of units with thresholds uniform on [-1, 1], rho(0) = 1."""
    # Branches by jnp.where (not clip): a clipped argument has a one-sided autodiff
    # derivative at the range's ends (JAX gives half of it at x = 1).
    return jnp.where(x > 1.0, 4.0 * x, jnp.where(x < -1.0, 0.0, (1.0 + x) ** 2))


def tone_target(R, tone, objective, primary_moment_arm):
    """a_t(R) (6,): the tone target of the activation QP at rotation R (see module docstring).

    ``primary_moment_arm`` (6, 3), m: the muscles' moment arms (torque per newton) in
    primary gaze; only their directions are used."""
    u = primary_moment_arm / jnp.linalg.norm(primary_moment_arm, axis=1, keepdims=True)
    theta = u @ log_so3(R)
    w = objective.recruitment_weight
    rho = recruitment_drive(theta / objective.recruitment_range)
    return tone * ((1.0 - w) + w * rho)
