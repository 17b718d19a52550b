r"""What an eye's command is: the horizontal recti's share and the cyclovertical muscles'.

The command an eye receives in a version (the activations of its six muscles, order of
:data:`pineye.model.patient.MUSCLES`) is the healthy twin's, composed of two parts:

* the horizontal recti (LR, MR) receive the twin's command for the gaze plus the horizontal
  vergence offset :math:`\delta` of a comitant (innervational) deviation: the command holding
  the twin at abduction :math:`\theta + \delta`. Vergence innervation is horizontal (it
  reaches the medial and lateral recti: Mays 1984, J Neurophysiol 51:1091; Mays & Porter
  1984, 51:1109);
* the cyclovertical muscles (SR, IR, SO, IO) receive the twin's command for the eye's own
  horizontal position in the orbit at the target's elevation: the share that holds an eye at
  that orbital position on the target's elevation (vertical fusion holds vertical alignment:
  a purely horizontal surgery neither creates a vertical deviation nor keeps a small one;
  Struck & Daley 2013, Br J Ophthalmol 97:1322; Cho & Lee 2014, J Korean Ophthalmol Soc
  55:1883).

This is the comitant (innervational) pathology's command (:mod:`pineye.surgery.pathology`);
a strength pathology (overacting, paretic) keeps the whole command of the gaze, which its
force fit holds. The plans' recession fits hold the command of the aligned eye: the
horizontal recti's for primary gaze + offset, the cyclovertical muscles' for primary gaze.

The eye's own position depends on the command, so the cyclovertical share is a fixed point
(:func:`pineye.solvers.versions.own_position_gaze` solves it, under the tolerance and
iteration limit of :data:`pineye.solving.TOLERANCES`). Before surgery a comitant eye
sits at :math:`\theta + \delta`, where the composed command is the twin's whole command for
:math:`\theta + \delta`: the deviation is comitant by construction. After a horizontal
surgery the eye returns toward :math:`\theta`, and its cyclovertical share follows it; the
earlier reading (the whole command for :math:`\theta + \delta` held after surgery) left the
cyclovertical muscles' share of an abducted gaze on an eye near primary gaze
(``pineye study comitance`` measures both).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

#: 1 for the horizontal recti (LR, MR), 0 for the cyclovertical muscles (SR, IR, SO, IO)
HORIZONTAL_RECTI = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
COMMAND_RULES = ("position", "gaze")
DEFAULT_COMMAND_RULE = "position"


def composed_command(horizontal, cyclovertical):
    """The command (n, 6) or (6,): the horizontal recti's activations from ``horizontal``
    (the command for gaze + vergence offset), the cyclovertical muscles' from
    ``cyclovertical`` (the command for the eye's own orbital position). numpy in, numpy
    out; jax in (traceable), jax out."""
    both_numpy = isinstance(horizontal, np.ndarray) and isinstance(cyclovertical, np.ndarray)
    xp = np if both_numpy else jnp
    m = xp.asarray(HORIZONTAL_RECTI)
    return m * xp.asarray(horizontal) + (1.0 - m) * xp.asarray(cyclovertical)
