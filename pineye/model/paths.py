r"""Muscle paths, a choice: straight (the seed paper's) or wrapped on the globe.

Each muscle runs origin O -> pulley P (a straight segment, behind the globe) -> insertion:

* ``"straight"``: P -> A straight, the tension acting at the path's anchor A along
  :math:`(P - A)/|P - A|`, even where that segment would cut the globe. The anchor is the
  insertion I (``Patient.path_anchor``; a recession moves both: a free straight segment to
  the recessed insertion), unless the path is held where the unoperated insertion held it
  (:func:`pineye.model.insertions.held_at`, a study's variant): the segment then keeps its
  line of action and the path is shorter by the arc from A to I along the sclera
  (``Patient.held_arc``, 0 otherwise), as a path lying on the globe would be;
* ``"wrapped"``: P -> tangent point T -> geodesic arc on the sclera -> I wherever the
  straight segment would cut the globe (:func:`pineye.model.wrapping.ellipsoid_path`: the
  shortest path outside the globe's ellipsoid about its geometric centre
  ``Patient.globe_centre``), straight where it clears it; the tension acts at the leaving point X
  (T wrapped, I otherwise) along :math:`(P - X)/|P - X|`.

The path length is :math:`L = |O - P| + L_{P \to I}` and the moment arm (torque per newton
about the centre of rotation, the joint) :math:`X \times (P - X)/|P - X|`. All six muscles
take the same rule: a muscle wraps only where its own straight segment would cut the globe,
which for the recti happens over much of the field (the LR in primary gaze); for the
obliques (trochlea -> SO insertion, IO origin -> insertion) the same test decides.

The choice is a static field of the patient pytree (``Patient.paths``, the name): a compiled
function is traced once per path choice (twice at most), and the default straight plant does
not carry the wrapped geometry in its graph (tracing both and selecting by ``jnp.where``
nearly doubled every compile). Patients of one choice share one compiled function.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import exported
from ..arrays import device_array
from ..errors import InputError
from .muscle import normalised_fibre_length
from .wrapping import ellipsoid_path

from ..choices import DEFAULT_PATHS, PATHS  # noqa: E402  ("straight", "wrapped"); "straight"


def check_paths(name) -> str:
    if not isinstance(name, str) or name not in PATHS:
        raise InputError(f"paths must be one of {', '.join(PATHS)}, got {name!r}")
    return name


def paths_name(patient) -> str:
    return patient.paths


def with_paths(patient, name: str):
    """The patient with its muscle paths switched to ``name`` (a static field: a compiled
    function retraces once for the other choice). Switched to wrapped paths for the first
    time, its LTI law gets its reference on them (:mod:`pineye.model.forcelaw`: the
    primary-gaze fibre lengths of the wrapped paths over l_opt, :func:`primary_path_lengths`,
    of this patient's geometry): a patient loaded on straight paths leaves it out, as its
    plans never read it (computing it compiles the wrapped path: seconds in a fresh
    process). One patient, not a stacked batch."""
    name = check_paths(name)
    law = patient.law
    if name == "wrapped" and law.wrapped_reference_fibre_length is None:
        patient = patient.replace(law=dataclasses.replace(
            law, wrapped_reference_fibre_length=device_array(
                primary_fibre_lengths(patient, "wrapped"))))
    return patient.replace(paths=name)


def primary_fibre_lengths(patient, paths: str):
    """The LTI law's reference on the path choice ``paths`` (:mod:`pineye.model.forcelaw`):
    the fibre lengths over l_opt (6,) of :func:`primary_path_lengths`, rigid tendons
    (:func:`pineye.model.muscle.normalised_fibre_length`); numpy for a concrete patient (no
    eager programs on the host), JAX for a traced one."""
    parts = (primary_lengths(patient, paths=paths), patient.tendon_slack_length,
             patient.optimal_fibre_length)
    if not any(isinstance(x, jax.core.Tracer) for x in parts):
        parts = [np.asarray(x) for x in parts]
    return normalised_fibre_length(*parts)


class Segments(NamedTuple):
    """The pulley -> insertion part of every path, head frame, SI; shapes (6,) or (6, 3)."""

    length: jax.Array  # m
    leaving_point: jax.Array  # where the tension acts on the globe (m, about the joint)
    direction: jax.Array  # unit leaving point -> pulley
    moment_arm: jax.Array  # leaving point x direction (m)
    arc_of_contact: jax.Array  # m on the sclera (0 straight or clear of the globe)


def pulley_segments(R, pulley, patient) -> Segments:
    """The pulley -> insertion segments at globe rotation R (globe -> head) for the head-frame
    pulley positions (6, 3), by the patient's path choice."""
    if patient.paths != "wrapped":
        anchor = patient.path_anchor @ R.T
        to_pulley = pulley - anchor
        straight = jnp.linalg.norm(to_pulley, axis=1)
        direction = to_pulley / straight[:, None]
        return Segments(straight - patient.held_arc, anchor, direction,
                        jnp.cross(anchor, direction), jnp.zeros_like(straight))
    insertion = patient.insertion @ R.T
    to_pulley = pulley - insertion
    straight = jnp.linalg.norm(to_pulley, axis=1)
    direction = to_pulley / straight[:, None]
    # wrapped, in the globe frame (where the ellipsoid's axes are x, y, z), rotated back
    w = jax.vmap(ellipsoid_path, in_axes=(0, 0, None, None))(
        pulley @ R, patient.insertion, patient.globe_centre, patient.semi_axes)
    use = w.wrapped
    w_leave = w.leaving_point @ R.T
    w_dir = (pulley - w_leave) / jnp.linalg.norm(pulley - w_leave, axis=1, keepdims=True)
    pick = use[:, None]
    leave = jnp.where(pick, w_leave, insertion)
    direction = jnp.where(pick, w_dir, direction)
    return Segments(jnp.where(use, w.length, straight), leave, direction,
                    jnp.cross(leave, direction), jnp.where(use, w.arc_of_contact, 0.0))


def primary_path_lengths(patient, paths: str) -> jax.Array:
    """Origin -> pulley -> insertion lengths (6,) in m in primary gaze, pulleys at rest, for
    the path choice ``paths`` (the reference of the LTI law, :mod:`pineye.model.forcelaw`)."""
    p = patient.replace(paths=check_paths(paths))
    seg = pulley_segments(jnp.eye(3), p.pulley, p)
    return jnp.linalg.norm(p.pulley - p.origin, axis=1) + seg.length


#: :func:`primary_path_lengths` jitted (one program per path choice, where op by op it
#: dispatched a dozen small ones), exported where the command line enables it
primary_lengths = exported.program(primary_path_lengths, "primary_path_lengths",
                                   static_argnames=("paths",))
