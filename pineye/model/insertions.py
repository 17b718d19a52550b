"""Moving an insertion along the sclera: the geometry of a recession (and of an
antero-posterior insertion perturbation), in SI.

The insertion of muscle m moves by an arc length r (m) along the sclera, in the plane of the
globe's geometric centre (``patient.globe_centre``, which need not be the centre of
rotation), the insertion and the muscle's primary-gaze pulley (its line of action), toward
the pulley (:func:`pineye.model.globe.recess_along_sclera`); r < 0 advances it. The surface it
moves on is the globe's ellipsoid scaled about its centre through the insertion
(:func:`shell`): the sclera itself for an insertion on it (the ratio is 1 to round-off), and
for a patient file that keeps an insertion off the sclera (``insertions="kept"``) the shell
through that point, so that a recession of 0 leaves it where it is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .globe import (angles_for_arcs, arc_length, plane_section, point_on_section,
                    recess_along_sclera, surface_ratio)


def shell(patient, i):
    """Semi-axes (3,) m of the globe's ellipsoid scaled about its centre through insertion i."""
    return patient.semi_axes * surface_ratio(patient.semi_axes, patient.insertion[i],
                                             patient.globe_centre)


def recessed(patient, muscle_mask, recession_m):
    """The patient with the masked muscle's insertion recessed by ``recession_m`` (m).

    A negative value advances the insertion. ``muscle_mask`` is one-hot (6,)."""
    i = jnp.argmax(muscle_mask)
    moved = recess_along_sclera(shell(patient, i), patient.insertion[i], patient.pulley[i],
                                recession_m, patient.globe_centre)
    return with_insertion(patient, muscle_mask, moved)


def with_insertion(patient, muscle_mask, point):
    """The patient with the masked muscle inserting at ``point`` (m, on the sclera); its
    path follows the insertion (``Patient.path_anchor`` moves with it: a free straight
    segment to the new insertion). :func:`held_at` keeps a path where it was held."""
    i = jnp.argmax(muscle_mask)
    move = muscle_mask[:, None] * (point - patient.insertion[i])[None, :]
    return patient.replace(insertion=patient.insertion + move)


def held_at(patient, unoperated):
    """The (operated) patient with every straight path held where the ``unoperated``
    patient's was (its anchors): a recession then shortens the path by its arc along the
    sclera and leaves the line of action (:mod:`pineye.model.paths`). The arc from each
    anchor to its insertion is taken in the plane of the globe's centre, the anchor and the
    primary-gaze pulley (the plane a recession moves the insertion in): + toward the pulley
    (a recession), - away (an advancement), 0 for an unoperated muscle. Wrapped paths
    (``Patient.paths == "wrapped"``) follow their insertion whatever the anchor; only their
    pulleys' coupling (:mod:`pineye.model.pulley`) is then held."""
    anchor = unoperated.path_anchor

    def arc(a, pulley, insertion):
        u, v = plane_section(a, pulley, patient.globe_centre)
        q = insertion - patient.globe_centre
        return arc_length(patient.semi_axes, u, v, jnp.arctan2(jnp.dot(q, v), jnp.dot(q, u)))

    return patient.replace(anchor_offset=anchor - patient.insertion, held_arc=jax.vmap(arc)(
        anchor, patient.pulley, patient.insertion))


def recession_path(patient, muscle_mask, recessions_m):
    """The masked muscle's insertion (k, 3; m) after each of the ascending recessions
    ``recessions_m`` (k,; m, >= 0): the points :func:`recessed` moves it to, along one path
    (:func:`pineye.model.globe.angles_for_arcs`), for a sweep over doses."""
    i = jnp.argmax(muscle_mask)
    c = patient.globe_centre
    u, v = plane_section(patient.insertion[i], patient.pulley[i], c)
    semi = shell(patient, i)
    phis = angles_for_arcs(semi, u, v, recessions_m)
    return jax.vmap(lambda phi: point_on_section(semi, u, v, phi, c))(phis)


def recession_chord(patient, muscle_mask, recession_m):
    """What a caliper reads (m): the straight distance between old and new insertion."""
    i = jnp.argmax(muscle_mask)
    moved = recess_along_sclera(shell(patient, i), patient.insertion[i], patient.pulley[i],
                                recession_m, patient.globe_centre)
    return jnp.linalg.norm(moved - patient.insertion[i])
