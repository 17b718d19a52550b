r"""OpenSim 4.x interop: a pineye patient as an .osim model, and an UPAT-style .osim as a patient.

**Export** (:func:`export_osim`). The globe is a body on a CustomJoint with UPAT v4's three
rotational coordinates (:mod:`pineye.interop.conventions`: R = Ry(q1) Rz(q2) Rx(q3)).

*The length-tension-innervation law* (pineye's default, :mod:`pineye.model.forcelaw`),
:math:`T = \sigma(F_0(a) + K (L - L_p))` with :math:`F_0(a) = F_{max}(f_A(l_p) a + s_P
f_P(l_p))`, is linear in the path length L at a given innervation: each muscle is exported
as an OpenSim ``PathSpring`` on the muscle's path, stiffness K and resting length
:math:`L_0 = L_p - F_0(a)/K` (:func:`lti_resting_lengths`), whose tension
:math:`K \max(0, L - L_0)` is the law with a hard clamp in place of pineye's smooth one (of
width w = 0.002 N: they differ by at most w·log 2, and by w·exp(-T/w) for a taut muscle of
tension T). The innervation is in the resting length: a model holds one activation vector
(change it with ``PathSpring.setRestingLength``, as :class:`pineye.interop.oracle.OpenSimEye`
does).

*The Hill/Millard law* (``force_law="hill"``): each
muscle is a ``Millard2012EquilibriumMuscle`` with pineye's F_max, l_opt and tendon slack, a
rigid tendon (``ignore_tendon_compliance``), no pennation, no fibre damping, zero minimum
activation, and UPAT v4's curve parameters (active: 0.55 / 0.70 / 1.80 l_opt, shallow slope
2.4, minimum 0; passive: strain 0 force -0.18, strain 1 force 0.40, the rest left to OpenSim,
which fills stiffness 2/0.58, low-force stiffness 0.2, curviness 0.75). Its path is the
straight origin (ground) -> pulley (ground) -> insertion (globe body) of pineye's plant, with
the insertion as pineye holds it (on the sclera; see the loader). Statically OpenSim's tension
is then :math:`F = F_{max}(f_A(\tilde l)\, a + f_P(\tilde l))`, pineye's law with Millard 2012's
curves evaluated exactly.

What the file cannot carry, it states in its ``<credits>`` note:

- **active pulleys**: the file holds each pulley at its primary-gaze position, a fixed
  ``PathPoint`` on the ground, and states pineye's rule (the pulley slides along its
  origin -> pulley axis by the coupled insertions' antero-posterior shift; the coupling
  matrix is in the note). OpenSim's gaze-dependent point, ``MovingPathPoint``, cannot state
  that rule: its location functions take one coordinate each (the insertion's shift depends
  on all three), and OpenSim applies the tension's work on a moving point to the
  coordinates, i.e. the globe would move the pulley, while in pineye (Demer's active-pulley
  hypothesis) the orbital layer moves it and its reaction is on the orbit. The oracle places
  the fixed points per gaze (:class:`pineye.interop.oracle.OpenSimEye` given the coupling,
  from OpenSim's own kinematics of the insertions);
- **orbital tissue**: pineye's law on the rotation vector w = log R,
  :math:`\tau = -k_1 w - k_3 w^{\circ 3}`, as one ``ExpressionBasedBushingForce`` from the
  ground to the globe (:func:`log_tissue_expressions`; default ``tissue="log"``), or, with
  ``tissue="fick"``, UPAT's law per coordinate (one ``ExpressionBasedCoordinateForce`` per
  coordinate, :math:`Q_i = -k_1 q_i - k_3 q_i^3`). The two agree for a rotation about one
  coordinate axis and differ at oblique gazes. Which is right is not measured: the
  constants (UPAT v4, Filip et al. 2018: "physiological constants" of Robinson 1969 and
  Collins et al. 1981, converted from g/deg and g/deg^3) and the stiffness data pineye uses
  (Simonsz et al. 1986, horizontal passive stiffness; Simonsz 1984, cyclotorsion; Kang et
  al. 2020, horizontal forced duction) were all taken along one axis from primary gaze, and
  UPAT applied them per Fick coordinate without a fit at oblique gazes. No data set
  here distinguishes the two extensions; pineye keeps the one that does not depend on a
  choice of angles (log R is the same in Fick, Helmholtz or any other coordinates; a
  per-coordinate law changes with the coordinate order) and both engines now state it;
- **wrapping**: the globe is a wrap object on the globe body at the globe's geometric centre
  (``Patient.globe_centre``, zero unless the centre of rotation is offset; the body's origin
  is the joint, the centre of rotation; the body's mass centre is the geometric centre too):
  a ``WrapSphere`` when its semi-axes are equal, a ``WrapEllipsoid`` otherwise. On wrapped
  paths (the patient's ``paths``, or ``wrapping=True``) every muscle's path wraps on it
  (``PathWrap``, OpenSim's ``hybrid`` method for an ellipsoid), as pineye's does wherever the
  straight segment would cut the globe; on straight paths it is there for display only. A
  wrapping object is shrunk by ``WRAP_CLEARANCE`` (relative, 1e-9: 12 pm) so that the
  insertion, on the sclera, is not inside it by round-off (an import then reads semi-axes
  1e-9 smaller). pineye wraps an ellipsoid by the geodesic (:mod:`pineye.model.wrapping`),
  OpenSim by its own method: they agree on a sphere to the clearance; on the -9 D
  ellipsoid over the +-35 deg field the lengths agree within 1e-4 (OpenSim's path is 2-3 um
  shorter than the shortest path outside the surface) and OpenSim's moment arms differ from
  the geodesic's, pineye's and an independent shooting solver's alike, by up to 0.34 %
  (recti) and 0.66 % (IO) (``benchmarks/opensim_wrap.py``);
- **passive-force scale** other than 1 has no Millard parameter: it is refused.

**Import** (:func:`import_osim`). A UPAT-style model — an eye body on a CustomJoint with those
three rotations, six Millard2012 muscles named like UPAT's (``r_Lateral_Rectus`` ... or ``LR``),
each with an origin and a pulley on the ground and an insertion on the eye, orbital tissue as
odd cubic coordinate forces (or pineye's own log-R bushing), the globe as a wrap ellipsoid (its translation on the eye body
is the globe's geometric centre relative to the joint) — becomes a pineye patient URDF
text that :func:`pineye.patient.load_patient_text` accepts. Wrapping is not stored (a patient
file has no path choice: load it with ``paths="wrapped"``) and said so in the patient's
description; anything else pineye cannot
carry (another joint, a missing muscle, a compliant tendon, pennation, other curve
parameters, path points that are not origin / pulley / insertion, a tissue law that is not
-k1 q - k3 q^3 with the same constants on the three coordinates) raises
:class:`pineye.errors.PatientFileError` naming it. The pulleys are fixed, as in the source
model, unless ``active_pulleys=True`` adds pineye's Demer rule.

The public UPAT v4 model ships in ``pineye/data/upat_v4/`` with its CC BY 4.0 attribution.
Export and import need no OpenSim installation; :func:`load_opensim_model` (for checks and
the oracle tests) does.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path
from xml.sax.saxutils import escape

import jax.numpy as jnp
import numpy as np

from ..errors import InputError, PatientFileError, PineyeError
from ..model.forcelaw import force_law_name, reference_fibre_length
from ..model.globe import project_radially, radial_distance_to_surface
from ..model.paths import paths_name
from ..model.patient import (
    MUSCLES,
    RECTI,
    MuscleSpec,
    Patient,
    PatientModel,
    PatientSpec,
    load_patient,
    load_patient_text,
    parse_patient_xml,
    to_urdf,
)
from .conventions import (
    BODY,
    COORDINATES,
    JOINT,
    MUSCLE_NAMES,
    OPENSIM_MUSCLE,
    ROTATION_AXES,
    SIDE_PREFIX,
)

UPAT_V4_FILE = "UPAT_Eye_Model_Passive_Pulleys_v4.osim"
UPAT_V4_SOURCE = (
    "UPAT oculomotor model v4 (Filip K, Stanev D, Moustakas K 2018, An Open-Source OpenSim "
    "Oculomotor Model for Kinematics and Dynamics Simulation, arXiv:1807.07332; "
    "github.com/mitkof6/upat_eye_model, model/UPAT_Eye_Model_Passive_Pulleys_v4.osim, "
    "CC BY 4.0)"
)

# UPAT v4's Millard 2012 curve parameters (the same for its six muscles).
ACTIVE_CURVE = {
    "min_norm_active_fiber_length": 0.55,
    "transition_norm_fiber_length": 0.70,
    "max_norm_active_fiber_length": 1.8,
    "shallow_ascending_slope": 2.4,
    "minimum_value": 0.0,
}
PASSIVE_CURVE = {"strain_at_zero_force": -0.18, "strain_at_one_norm_force": 0.40}
_CURVE_TOLERANCE = 1e-9
# Relative shrink of the exported wrap object: the insertion, on the sclera, must not fall
# inside it by round-off (OpenSim then does not wrap); 1e-9 of 12 mm is 12 pm.
WRAP_CLEARANCE = 1e-9

# Demer's rule as pineye's shipped patients state it (pineye.pulley): recti follow their own
# insertion, the IO pulley half the IR insertion, the SO trochlea is fixed.
DEMER_COUPLING = {"LR": ("LR", 1.0), "MR": ("MR", 1.0), "SR": ("SR", 1.0), "IR": ("IR", 1.0),
                  "SO": ("SO", 0.0), "IO": ("IR", 0.5)}


# ----------------------------------------------------------------------------- bundled model


def upat_v4_text() -> str:
    """The bundled UPAT v4 .osim, as published (OpenSim 3.3 format, FixationController)."""
    return (resources.files("pineye.data").joinpath("upat_v4").joinpath(UPAT_V4_FILE)
            .read_text(encoding="utf-8"))


def standalone_osim_text(text: str) -> str:
    """A UPAT-style .osim that OpenSim 4 loads without its plugin: the FixationController
    (UPAT's compiled plugin) is removed and relative socket paths are made absolute."""
    text = re.sub(r"<FixationController\b.*?</FixationController>", "", text, flags=re.S)
    text = re.sub(r"connectee_name>(?:\.\./)+ground<", "connectee_name>/ground<", text)
    text = re.sub(r"connectee_name>(?:\.\./)+(\w+_eye)<", r"connectee_name>/bodyset/\1<", text)
    return text


# ----------------------------------------------------------------------------- export


def _n(x) -> str:
    """A float written with every digit it has (round-trips exactly)."""
    return repr(float(x))


def _v(x) -> str:
    return " ".join(repr(float(c)) for c in np.asarray(x, dtype=float).ravel())


# ----------------------------------------------------------------------------- file boundary
#
# The input and output rules (pineye.inputs, pineye.outputs) and the argument checks of the
# public functions, kept apart from what is exported or imported.


def _export_arguments(source, path, force, activations, name, damping, wrapping):
    """Check export_osim's arguments before any work: (activations, name, damping, wrapping,
    output path or None)."""
    from ..checks import optional_number, text, vector
    from ..outputs import check_output_file

    if not isinstance(source, (str, os.PathLike, PatientModel, Patient)):
        raise InputError("export_osim needs a PatientModel, a Patient or a patient file path, "
                         f"got {type(source).__name__}")
    if not isinstance(force, bool):
        raise InputError(f"force must be True or False, got {force!r}")
    if wrapping is not None and not isinstance(wrapping, (bool, np.bool_)):
        raise InputError(f"wrapping must be True, False or None, got {wrapping!r}")
    a = (np.zeros(6) if activations is None
         else vector(activations, "activations", 6, lo=0.0, hi=1.0, names=MUSCLES))
    name = None if name is None else text(name, "model name", 200)
    damping = optional_number(damping, "tissue damping (N·m·s/rad)", 0.0, 1e3) or 0.0
    out = None if path is None else check_output_file(path, force, "OpenSim model file")
    return a, name, damping, wrapping, out


def _write_output(path, text: str, force: bool) -> None:
    from ..outputs import write_text

    write_text(path, text, force, "OpenSim model file")


def _read_osim(source, what: str = "OpenSim model") -> tuple[str, str]:
    """(where, text) of an .osim given as a path or as XML text, by the input rule."""
    from ..inputs import read_user_file

    if isinstance(source, os.PathLike) or (isinstance(source, str)
                                           and not source.lstrip().startswith("<")):
        return f"{what} {os.fspath(source)}", read_user_file(source, what,
                                                             error=PatientFileError)
    if isinstance(source, str):
        return what, source
    raise InputError(f"{what} must be a .osim path or its XML text, got "
                     f"{type(source).__name__}")


def _file_content(fn):
    """Decorator of the importer: a value of the file that Python cannot read as what it must
    be (``float('abc')``, a missing element's None, an out-of-range index) is the file's
    problem, raised as a :class:`PatientFileError` naming it, never a foreign exception."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except PineyeError:
            raise
        except (ValueError, TypeError, KeyError, IndexError, OverflowError,
                ZeroDivisionError, AttributeError) as exc:
            raise PatientFileError(f"OpenSim model: a value cannot be read ({exc})") from None

    return wrapper


def _import_arguments(side, name, active_pulleys, out, force):
    from ..checks import choice, text
    from ..outputs import check_output_file

    choice(side, "side", tuple(BODY))
    if name is not None:
        text(name, "patient name", 200)
    for flag, value in (("active_pulleys", active_pulleys), ("force", force)):
        if not isinstance(value, (bool, np.bool_)):
            raise InputError(f"{flag} must be True or False, got {value!r}")
    return None if out is None else check_output_file(out, force, "patient file")


def _resolve(source):
    """(name, side, Patient pytree, note on the pulleys) of what export_osim was given."""
    if isinstance(source, (str, Path)):
        source = load_patient(source, pulleys="fixed")
    if isinstance(source, PatientModel):
        pulleys = source.pulleys
        return source.name, source.side, source.patient, pulleys
    if isinstance(source, Patient):
        side = "right" if float(source.side) > 0 else "left"
        active = bool(np.any(np.asarray(source.pulley_coupling) != 0))
        return "pineye_patient", side, source, "active" if active else "fixed"
    raise InputError(f"export_osim needs a PatientModel, a Patient or a patient file path, got "
                     f"{type(source).__name__}")


TISSUE_LAWS = ("log", "fick")
LOG_TISSUE_SUFFIX = "_orbital_tissue"


def log_tissue_expressions(k1: float, k3: float) -> tuple[str, str, str]:
    r"""pineye's orbital tissue law on log R as the three moment expressions of an OpenSim
    ``ExpressionBasedBushingForce`` from the ground (frame 1) to the globe (frame 2).

    The bushing measures the globe's rotation by body-fixed X-Y-Z angles
    (:math:`R = R_x(\theta_x) R_y(\theta_y) R_z(\theta_z)`, ``theta_x`` ...) and applies
    minus each expression as the generalized force on its angle (measured: OpenSim 4.6).
    With :math:`w = \log R` (the rotation vector, head frame: :math:`w = \varphi\, v / (2
    \sin\varphi)`, v = (R_32 - R_23, R_13 - R_31, R_21 - R_12), :math:`\varphi =
    \arctan(|v|/2 / ((\mathrm{tr} R - 1)/2))`, below 90 deg) and the head-frame torque
    :math:`\tau = -k_1 w - k_3 w^{\circ 3}` (N·m), the expressions are
    :math:`N^T (k_1 w + k_3 w^{\circ 3})`, N = [e_x, R_x e_y, R_x R_y e_z] the angles'
    axes in the ground frame: the generalized forces :math:`N^T \tau` of pineye's torque.
    """
    cx, sx, cy, sy, cz, sz = ("cos(theta_x)", "sin(theta_x)", "cos(theta_y)", "sin(theta_y)",
                              "cos(theta_z)", "sin(theta_z)")
    r = [[f"{cy}*{cz}", f"-{cy}*{sz}", f"{sy}"],
         [f"({cx}*{sz}+{sx}*{sy}*{cz})", f"({cx}*{cz}-{sx}*{sy}*{sz})", f"(-{sx}*{cy})"],
         [f"({sx}*{sz}-{cx}*{sy}*{cz})", f"({sx}*{cz}+{cx}*{sy}*{sz})", f"{cx}*{cy}"]]
    v = [f"({r[2][1]}-{r[1][2]})", f"({r[0][2]}-{r[2][0]})", f"({r[1][0]}-{r[0][1]})"]
    # |v|/2 = sin(phi), shifted by 1e-300 so that primary gaze gives the limit 1/(2 cos 0)
    half_norm = f"(0.5*sqrt({v[0]}^2+{v[1]}^2+{v[2]}^2)+1e-300)"
    cos_angle = f"(0.5*({r[0][0]}+{r[1][1]}+{r[2][2]}-1))"
    factor = f"(atan({half_norm}/{cos_angle})/(2*{half_norm}))"
    w = [f"({vi}*{factor})" for vi in v]
    t = [f"({k1!r}*{wi}+{k3!r}*cube({wi}))" for wi in w]
    return t[0], f"{cx}*{t[1]}+{sx}*{t[2]}", f"{sy}*{t[0]}-{sx}*{cy}*{t[1]}+{cx}*{cy}*{t[2]}"


def lti_resting_lengths(patient, activations) -> np.ndarray:
    """PathSpring resting lengths L_0 = L_p - F_0(a)/K (6,) m of the LTI law at activations a:
    L_p = l_p l_opt + l_T the primary-gaze path length of the unoperated eye on the patient's
    path choice, F_0(a) = F_max (f_A(l_p) a + s_P f_P(l_p)) (N), K (N/m)."""
    p = patient
    ref = np.asarray(reference_fibre_length(p))
    l_opt = np.asarray(p.optimal_fibre_length)
    reference_length = ref * l_opt + np.asarray(p.tendon_slack_length)
    f_max = np.asarray(p.f_max)
    f0 = f_max * (np.asarray(p.curves.active(jnp.asarray(ref))) * np.asarray(activations, float)
                  + float(p.passive_scale) * np.asarray(p.curves.passive(jnp.asarray(ref))))
    return reference_length - f0 / np.asarray(p.law.stiffness)


def export_osim(source, path: str | Path | None = None, *, activations=None,
                name: str | None = None, tissue_damping_nms_per_rad: float = 0.0,
                wrapping: bool | None = None, tissue: str = "log", force: bool = False) -> str:
    """Write an OpenSim 4.x model of a pineye patient; return its XML text.

    source: a :class:`~pineye.patient.PatientModel`, a patient file path, or a
    :class:`~pineye.patient.Patient` pytree (e.g. one with a fitted F_max or a recessed
    insertion); activations: six values in [0, 1] written as the muscles' default
    activations (default 0); tissue_damping_nms_per_rad: an optional viscous term
    -c·qdot (N·m·s/rad) on each coordinate for users who simulate dynamics (UPAT uses
    0.002; pineye is static and does not); wrapping: the paths wrap the globe (default: when
    the patient's paths are wrapped, :mod:`pineye.model.paths`); tissue: "log" (pineye's
    law on log R, one ``ExpressionBasedBushingForce``: :func:`log_tissue_expressions`) or
    "fick" (UPAT's law per coordinate, three ``ExpressionBasedCoordinateForce``). See the
    module docstring for what is exported. The file is written by the output rule
    (:mod:`pineye.outputs`): atomically, never through a symlink, never over an existing file
    without ``force``.
    """
    if tissue not in TISSUE_LAWS:
        raise InputError(f"tissue must be one of {', '.join(TISSUE_LAWS)}, got {tissue!r}")
    activations, name, tissue_damping_nms_per_rad, wrapping, path = _export_arguments(
        source, path, force, activations, name, tissue_damping_nms_per_rad, wrapping)
    eye_name, side, p, pulley_mode = _resolve(source)
    wrap = paths_name(p) == "wrapped" if wrapping is None else bool(wrapping)
    name = name or eye_name
    a = np.zeros(6) if activations is None else np.asarray(activations, dtype=float)
    if a.shape != (6,) or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        raise InputError(f"activations must be six numbers in [0, 1], got {activations!r}")
    passive_scale = float(p.passive_scale)
    lti = force_law_name(p) == "lti"
    if not lti and abs(passive_scale - 1.0) > 1e-12:
        raise InputError(
            f"passive force scale {passive_scale:g} has no Millard2012 equivalent (its passive "
            "curve has no force scale); export a patient with passive scale 1")
    c = float(tissue_damping_nms_per_rad)
    if not math.isfinite(c) or c < 0:
        raise InputError(f"tissue damping must be a finite, non-negative number, got {c!r}")
    arrays = {k: np.asarray(getattr(p, k), dtype=float) for k in
              ("origin", "pulley", "insertion", "f_max", "optimal_fibre_length",
               "tendon_slack_length", "semi_axes", "globe_centre")}
    for key, arr in arrays.items():
        if not np.all(np.isfinite(arr)):
            raise InputError(f"patient {name}: {key} is not finite")
    k1, k3 = float(p.orbital_k_linear), float(p.orbital_k_cubic)
    semi = arrays["semi_axes"]
    centre = arrays["globe_centre"]  # the globe's geometric centre on the body (joint = 0)
    at_centre = _v(centre) if np.any(centre) else "0 0 0"
    body, joint, coords = BODY[side], JOINT[side], COORDINATES[side]
    prefix = SIDE_PREFIX[side]
    if lti:
        resting = lti_resting_lengths(p, a)
        law_note = (
            "Muscles: pineye's length-tension-innervation law T = F0(a) + K (L - L_p), "
            "clamped at 0, as a PathSpring on each muscle's path: stiffness K, resting "
            "length L_p - F0(a)/K for the activations " + _v(a) + " (LR MR SR IR SO IO); "
            "F0(a) = F_max (f_A(l_p) a + s_P f_P(l_p)) at the primary-gaze fibre length l_p "
            "(pineye's force-length table; pineye's clamp is smooth, of width "
            f"{float(p.law.clamp_width)!r} N)")
    else:
        law_note = ("Muscles: Millard2012EquilibriumMuscle, rigid tendon, no pennation, no fibre "
                    "damping, curve parameters of UPAT v4")
    note = (
        f"Exported by pineye from patient {name!r} ({side} eye). Units m, N, rad; ground = "
        "pineye's head frame at the globe centre (x anterior, y up, z to the subject's right). "
        f"Rotation R = Ry({coords[0]}) Rz({coords[1]}) Rx({coords[2]}) as in UPAT v4 ("
        f"{coords[0]} = minus pineye's raw Fick horizontal angle). "
        + (f"Pulleys: FIXED at their primary-gaze positions (pineye's patient had {pulley_mode} "
           "pulleys). " if pulley_mode != "active" else
           "Pulleys: ACTIVE in pineye (Demer's rule: pulley i slides along its unit origin -> "
           "pulley axis a_i by s_i with s_i a_i,x = sum_j C_ij (x of R I_j - x of I_j), C = "
           + _v(np.asarray(p.pulley_coupling)) + " row by row, muscles LR MR SR IR SO IO); "
           "written at their primary-gaze positions: place them per gaze (a MovingPathPoint "
           "cannot state the rule, and would make the globe do the pulley's work). ")
        + "Paths: "
        + ("origin -> pulley -> insertion, wrapping the globe where the straight segment would "
           "cut it (PathWrap on the globe's wrap object). "
           + ("" if np.all(semi == semi[0]) else
              "pineye's wrapped path on the ellipsoid is the geodesic; OpenSim's "
              "WrapEllipsoid is not one (on the -9 D eye its moment arms differ from the "
              "geodesic's by up to 0.7 %). ") if wrap else
           "straight origin -> pulley -> insertion, no wrapping (the wrap object is the globe "
           "for display only). ")
        + ("" if not np.any(centre) else
           f"The wrap object and the mass centre sit at the globe's geometric centre "
           f"{_v(centre)} m from the joint, which is the measured centre of rotation. ") +
        "Insertions as pineye holds them. Orbital tissue: "
        + (f"pineye's law on the rotation vector w = log R, torque -{k1!r}*w - {k3!r}*w^3 N m "
           "(per head-frame axis), as an ExpressionBasedBushingForce ground -> globe whose "
           "moment expressions are that torque's generalized forces on the bushing's X-Y-Z "
           "angles (UPAT applies the same constants per coordinate; the two agree on the "
           "coordinate axes and differ at oblique gazes). " if tissue == "log" else
           f"UPAT's law per coordinate, Q = -{k1!r}*q - {k3!r}*q^3 N m (pineye's default "
           "applies it to log R; the two differ at oblique gazes). ") + law_note
        + ". Geometry and mechanics: " + UPAT_V4_SOURCE + "."
    )
    mass = 0.0075
    ixx = mass * (semi[1] ** 2 + semi[2] ** 2) / 5
    iyy = mass * (semi[0] ** 2 + semi[2] ** 2) / 5
    izz = mass * (semi[0] ** 2 + semi[1] ** 2) / 5
    L = []
    L.append('<?xml version="1.0" encoding="UTF-8" ?>')
    L.append('<OpenSimDocument Version="40000">')
    L.append(f'  <Model name="{escape(name)}">')
    L.append(f"    <credits>{escape(note)}</credits>")
    L.append("    <publications>Filip K, Stanev D, Moustakas K (2018) arXiv:1807.07332; "
             "Iskander J et al. (2018) J Biomech 71:208-216</publications>")
    L.append("    <length_units>meters</length_units>")
    L.append("    <force_units>N</force_units>")
    L.append("    <gravity>0 0 0</gravity>")
    L.append('    <Ground name="ground"/>')
    L.append('    <BodySet name="bodyset"><objects>')
    L.append(f'      <Body name="{body}">')
    L.append('        <WrapObjectSet name="wrapobjectset"><objects>')
    sphere = bool(np.all(semi == semi[0]))
    shrunk = semi * (1.0 - WRAP_CLEARANCE) if wrap else semi
    L.append(f'          <{"WrapSphere" if sphere else "WrapEllipsoid"} name="{body}_globe">')
    L.append("            <xyz_body_rotation>0 0 0</xyz_body_rotation>")
    L.append(f"            <translation>{at_centre}</translation>")
    L.append("            <quadrant>all</quadrant>")
    L.append(f"            <radius>{_n(shrunk[0])}</radius>" if sphere else
             f"            <dimensions>{_v(shrunk)}</dimensions>")
    L.append(f'          </{"WrapSphere" if sphere else "WrapEllipsoid"}>')
    L.append("        </objects><groups/></WrapObjectSet>")
    L.append(f"        <mass>{mass!r}</mass>")
    L.append(f"        <mass_center>{at_centre}</mass_center>")
    L.append(f"        <inertia>{_n(ixx)} {_n(iyy)} {_n(izz)} 0 0 0</inertia>")
    L.append("      </Body>")
    L.append("    </objects><groups/></BodySet>")
    L.append('    <JointSet name="jointset"><objects>')
    L.append(f'      <CustomJoint name="{joint}">')
    L.append("        <socket_parent_frame>/ground</socket_parent_frame>")
    L.append(f"        <socket_child_frame>/bodyset/{body}</socket_child_frame>")
    L.append("        <coordinates>")
    ranges = (0.785398, 0.785398, 0.349066)
    for cname, rng in zip(coords, ranges):
        L.append(f'          <Coordinate name="{cname}"><default_value>0</default_value>'
                 f"<range>{-rng} {rng}</range><clamped>false</clamped></Coordinate>")
    L.append("        </coordinates>")
    L.append("        <SpatialTransform>")
    for i, (cname, axis) in enumerate(zip(coords, ROTATION_AXES), start=1):
        L.append(f'          <TransformAxis name="rotation{i}"><coordinates>{cname}</coordinates>'
                 f'<axis>{_v(axis)}</axis><LinearFunction name="function">'
                 "<coefficients>1 0</coefficients></LinearFunction></TransformAxis>")
    for i, axis in enumerate(((1, 0, 0), (0, 1, 0), (0, 0, 1)), start=1):
        L.append(f'          <TransformAxis name="translation{i}"><coordinates></coordinates>'
                 f'<axis>{_v(axis)}</axis><Constant name="function"><value>0</value></Constant>'
                 "</TransformAxis>")
    L.append("        </SpatialTransform>")
    L.append("      </CustomJoint>")
    L.append("    </objects><groups/></JointSet>")
    L.append('    <ForceSet name="forceset"><objects>')
    for i, m in enumerate(MUSCLES):
        mname = prefix + OPENSIM_MUSCLE[m]
        if lti:
            L.append(f'      <PathSpring name="{mname}">')
        else:
            L.append(f'      <Millard2012EquilibriumMuscle name="{mname}">')
            L.append("        <min_control>0</min_control><max_control>1</max_control>")
        L.append('        <GeometryPath name="path"><PathPointSet><objects>')
        for label, frame, point in (("origin", "/ground", arrays["origin"][i]),
                                    ("pulley", "/ground", arrays["pulley"][i]),
                                    ("insertion", f"/bodyset/{body}", arrays["insertion"][i])):
            L.append(f'          <PathPoint name="{m}-{label}"><socket_parent_frame>{frame}'
                     f"</socket_parent_frame><location>{_v(point)}</location></PathPoint>")
        L.append("        </objects><groups/></PathPointSet>")
        if wrap:
            L.append('        <PathWrapSet><objects><PathWrap name="globe_wrap">'
                     f"<wrap_object>{body}_globe</wrap_object><method>hybrid</method>"
                     "<range>-1 -1</range></PathWrap></objects><groups/></PathWrapSet>")
        L.append("        </GeometryPath>")
        if lti:
            L.append(f"        <resting_length>{_n(resting[i])}</resting_length>")
            L.append(f"        <stiffness>{_n(p.law.stiffness[i])}</stiffness>")
            L.append("        <dissipation>0</dissipation>")
            L.append("      </PathSpring>")
            continue
        L.append(f"        <max_isometric_force>{_n(arrays['f_max'][i])}</max_isometric_force>")
        L.append(f"        <optimal_fiber_length>{_n(arrays['optimal_fibre_length'][i])}"
                 "</optimal_fiber_length>")
        L.append(f"        <tendon_slack_length>{_n(arrays['tendon_slack_length'][i])}"
                 "</tendon_slack_length>")
        L.append("        <pennation_angle_at_optimal>0</pennation_angle_at_optimal>")
        L.append("        <ignore_tendon_compliance>true</ignore_tendon_compliance>")
        L.append("        <ignore_activation_dynamics>false</ignore_activation_dynamics>")
        L.append("        <fiber_damping>0</fiber_damping>")
        L.append(f"        <default_activation>{float(a[i])!r}</default_activation>")
        L.append("        <minimum_activation>0</minimum_activation>")
        L.append("        <ActiveForceLengthCurve>"
                 + "".join(f"<{k}>{v!r}</{k}>" for k, v in ACTIVE_CURVE.items())
                 + "</ActiveForceLengthCurve>")
        L.append("        <FiberForceLengthCurve>"
                 + "".join(f"<{k}>{v!r}</{k}>" for k, v in PASSIVE_CURVE.items())
                 + "</FiberForceLengthCurve>")
        L.append("      </Millard2012EquilibriumMuscle>")
    damping = f"-{c!r}*qdot" if c > 0 else ""
    if tissue == "log":
        mx, my, mz = log_tissue_expressions(k1, k3)
        L.append(f'      <ExpressionBasedBushingForce name="{body}{LOG_TISSUE_SUFFIX}">'
                 "<socket_frame1>/ground</socket_frame1>"
                 f"<socket_frame2>/bodyset/{body}</socket_frame2>"
                 f"<Mx_expression>{mx}</Mx_expression><My_expression>{my}</My_expression>"
                 f"<Mz_expression>{mz}</Mz_expression><Fx_expression>0</Fx_expression>"
                 "<Fy_expression>0</Fy_expression><Fz_expression>0</Fz_expression>"
                 f"<rotational_damping>{c!r} {c!r} {c!r}</rotational_damping>"
                 "</ExpressionBasedBushingForce>")
    for cname in (coords if tissue == "fick" else ()):
        L.append(f'      <ExpressionBasedCoordinateForce name="{cname}_tissue">'
                 f"<coordinate>{cname}</coordinate>"
                 f"<expression>-{k1!r}*q-{k3!r}*q^3{damping}</expression>"
                 "</ExpressionBasedCoordinateForce>")
    L.append("    </objects><groups/></ForceSet>")
    L.append("  </Model>")
    L.append("</OpenSimDocument>")
    text = "\n".join(L) + "\n"
    if path is not None:
        _write_output(path, text, force)
    return text


def load_opensim_model(text_or_path):
    """An initialised ``opensim.Model`` (and its default state) from .osim text or a path.

    Needs the ``opensim`` package (``pip install opensim``); UPAT-style plugin components are
    stripped (:func:`standalone_osim_text`)."""
    try:
        import opensim as osim
    except ImportError:  # pragma: no cover - depends on the environment
        raise InputError("loading an .osim model needs the 'opensim' package "
                         "(pip install opensim)") from None
    import os
    import tempfile

    _, text = _read_osim(text_or_path)
    fd, tmp = tempfile.mkstemp(suffix=".osim")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(standalone_osim_text(text))
        model = osim.Model(tmp)
    finally:
        os.unlink(tmp)
    state = model.initSystem()
    return model, state


# ----------------------------------------------------------------------------- import


def _floats(text, n, what):
    try:
        vals = np.array([float(t) for t in (text or "").split()])
    except ValueError:
        raise PatientFileError(f"{what}: {text!r} is not a list of numbers") from None
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise PatientFileError(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals


def _child_text(el, tag, default=None):
    found = el.find(tag)
    if found is None or found.text is None or not found.text.strip():
        return default
    return found.text.strip()


def _socket(el, name):
    """The frame path of a socket, in the 3.3/4.0 (``_connectee_name``) or 4.x spelling."""
    raw = _child_text(el, f"socket_{name}_connectee_name") or _child_text(el, f"socket_{name}")
    return (raw or "").rstrip("/").split("/")[-1]


_SAFE_EXPRESSION = re.compile(r"^[0-9eE+\-*/^().q]*$")


def _odd_cubic(expression: str, what: str) -> tuple[float, float]:
    """(k1, k3) of a tissue expression equal to -k1 q - k3 q^3 at qdot = 0."""
    expr = expression.replace(" ", "").replace("qdot", "0")
    if not _SAFE_EXPRESSION.match(expr):
        raise PatientFileError(f"{what}: cannot read the expression {expression!r}")
    code = expr.replace("^", "**")

    def f(q):
        try:
            return float(eval(code, {"__builtins__": {}}, {"q": q}))  # noqa: S307 - filtered
        except Exception:
            raise PatientFileError(f"{what}: cannot evaluate {expression!r}") from None

    # Odd-cubic fit from q = 0.1, 0.2; check it at three more points.
    a1, a2 = f(0.1), f(0.2)
    c3 = (a2 - 2 * a1) / (0.2**3 - 2 * 0.1**3)
    c1 = (a1 - c3 * 0.1**3) / 0.1
    for q in (-0.3, 0.05, 0.4):
        if abs(f(q) - (c1 * q + c3 * q**3)) > 1e-12 * max(1.0, abs(f(q))):
            raise PatientFileError(
                f"{what}: the tissue law {expression!r} is not -k1*q - k3*q^3 (pineye's orbital "
                "tissue is linear plus cubic)")
    return -c1, -c3


def _muscle_key(name: str, prefix: str) -> str | None:
    if name.startswith(prefix) and name[len(prefix):] in MUSCLE_NAMES:
        return MUSCLE_NAMES[name[len(prefix):]]
    if name in MUSCLES:
        return name
    bare = name[len(prefix):] if name.startswith(prefix) else name
    return bare if bare in MUSCLES else None


@_file_content
def import_osim(source, out: str | Path | None = None, *, side: str = "right",
                name: str | None = None, active_pulleys: bool = False,
                force: bool = False, project_insertions: bool = False) -> str:
    """A pineye patient URDF (text) from a UPAT-style OpenSim eye (.osim path or text).

    side: which eye of the model to carry ('right': ``r_eye``, 'left': ``l_eye``);
    active_pulleys: add pineye's Demer rule (the source's pulleys are fixed points);
    project_insertions: move each insertion radially onto the globe's sclera (by
    :func:`insertion_offsets`, stated in the patient's description) instead of keeping the
    file's points (``insertions="kept"`` in the patient file: both engines then attach the
    muscles at the same points);
    out: also write the file there (refused if it exists unless ``force``).
    The text is validated by pineye's loader before it is returned.
    Raises :class:`pineye.errors.PatientFileError` naming what cannot be carried over.
    """
    from ..inputs import parse_xml

    out = _import_arguments(side, name, active_pulleys, out, force)
    where, text = _read_osim(source)
    root = parse_xml(text, where, error=PatientFileError)
    model = root.find("Model") if root.tag == "OpenSimDocument" else None
    if model is None:
        raise PatientFileError(f"{where}: no <OpenSimDocument><Model> (not an .osim file)")
    units = (_child_text(model, "length_units", "meters") or "meters").lower()
    if units not in ("meters", "m"):
        raise PatientFileError(f"{where}: length units {units!r} (only meters are read)")
    body_name, joint_coords = BODY[side], COORDINATES[side]
    body = next((b for b in model.iter("Body") if b.get("name") == body_name), None)
    if body is None:
        raise PatientFileError(f"{where}: no body {body_name!r} (the {side} eye)")
    notes: list[str] = []

    # --- the joint: CustomJoint ground -> eye, Ry Rz Rx, no translation
    joint = None
    for tag in ("CustomJoint", "BallJoint", "PinJoint", "GimbalJoint", "FreeJoint",
                "UniversalJoint", "WeldJoint", "EllipsoidJoint"):
        for j in model.iter(tag):
            if _socket(j, "child_frame") == body_name:
                joint = j
    if joint is None:
        raise PatientFileError(f"{where}: no joint moves the body {body_name!r}")
    if joint.tag != "CustomJoint":
        raise PatientFileError(
            f"{where}: joint {joint.get('name')!r} is a {joint.tag}; pineye reads a CustomJoint "
            "with rotations about y, z, x (UPAT v4)")
    offset = np.zeros(3)
    parent = _socket(joint, "parent_frame")
    if parent != "ground":
        frame = next((f for f in joint.iter("PhysicalOffsetFrame") if f.get("name") == parent), None)
        if frame is None or _socket(frame, "parent") != "ground":
            raise PatientFileError(f"{where}: joint {joint.get('name')!r} hangs from {parent!r}, "
                                   "not from the ground (the orbit)")
        if np.any(_floats(_child_text(frame, "orientation", "0 0 0"), 3, parent) != 0):
            raise PatientFileError(f"{where}: joint frame {parent!r} is rotated; pineye reads a "
                                   "globe centred in an unrotated head frame")
        offset = _floats(_child_text(frame, "translation", "0 0 0"), 3, parent)
    axes = joint.findall("SpatialTransform/TransformAxis")
    rot = [a for a in axes if a.get("name", "").startswith("rotation")]
    trans = [a for a in axes if a.get("name", "").startswith("translation")]
    got = [(_child_text(a, "coordinates", ""), tuple(_floats(_child_text(a, "axis"), 3, "axis")))
           for a in rot]
    want = list(zip(joint_coords, ROTATION_AXES))
    if got != want or any(_child_text(a, "LinearFunction/coefficients") is None
                          or tuple(_floats(_child_text(a, "LinearFunction/coefficients"), 2,
                                           "coefficients")) != (1.0, 0.0) for a in rot):
        raise PatientFileError(
            f"{where}: joint {joint.get('name')!r} rotations are {got}; pineye reads "
            f"{want} with identity functions (R = Ry Rz Rx, UPAT v4)")
    for a in trans:
        if _child_text(a, "coordinates", "") or float(_child_text(a, "Constant/value", "0")) != 0:
            raise PatientFileError(f"{where}: joint {joint.get('name')!r} translates the globe; "
                                   "pineye's globe only rotates about its centre")

    # --- muscles
    prefix = SIDE_PREFIX[side]
    found: dict[str, MuscleSpec] = {}
    all_muscle_tags = ("Millard2012EquilibriumMuscle", "Millard2012AccelerationMuscle", "PathSpring",
                       "Thelen2003Muscle", "DeGrooteFregly2016Muscle", "RigidTendonMuscle",
                       "McKibbenActuator", "Schutte1993Muscle_Deprecated")
    wrapped = []
    for tag in all_muscle_tags:
        for el in model.iter(tag):
            key = _muscle_key(el.get("name", ""), prefix)
            if key is None:
                continue
            what = f"{where}: muscle {el.get('name')!r}"
            if tag != "Millard2012EquilibriumMuscle":
                raise PatientFileError(f"{what} is a {tag}; pineye reads Millard2012EquilibriumMuscle "
                                       "(its force-length curves)")
            if key in found:
                raise PatientFileError(f"{what}: a second {key}")
            if (_child_text(el, "ignore_tendon_compliance", "false") or "").lower() != "true":
                raise PatientFileError(f"{what}: compliant tendon; pineye's tendons are rigid "
                                       "(ignore_tendon_compliance must be true)")
            if float(_child_text(el, "pennation_angle_at_optimal", "0")) != 0:
                raise PatientFileError(f"{what}: pennation; pineye's muscles have none")
            for curve, params in (("ActiveForceLengthCurve", ACTIVE_CURVE),
                                  ("FiberForceLengthCurve", PASSIVE_CURVE)):
                c = el.find(curve)
                for k, v in params.items():
                    raw = _child_text(c, k) if c is not None else None
                    if raw is None or abs(float(raw) - v) > _CURVE_TOLERANCE:
                        raise PatientFileError(
                            f"{what}: {curve} {k} = {raw!r}, not {v}; pineye carries one "
                            "force-length curve set, UPAT v4's")
                if curve == "FiberForceLengthCurve" and c is not None:
                    for k in ("stiffness_at_low_force", "stiffness_at_one_norm_force", "curviness"):
                        if _child_text(c, k) is not None:
                            raise PatientFileError(f"{what}: {curve} {k} is set; pineye's curve "
                                                   "is the one OpenSim fills in by default")
            if el.find("GeometryPath/PathWrapSet/objects/PathWrap") is not None:
                wrapped.append(key)
            pts = el.find("GeometryPath/PathPointSet/objects")
            points = list(pts) if pts is not None else []
            if [p.tag for p in points] != ["PathPoint"] * 3:
                raise PatientFileError(
                    f"{what}: path points {[p.tag for p in points]}; pineye reads three fixed "
                    "PathPoints: origin and pulley on the ground, insertion on the eye")
            frames = [_socket(p, "parent_frame") for p in points]
            if frames != ["ground", "ground", body_name]:
                raise PatientFileError(f"{what}: path point frames {frames}; expected "
                                       f"['ground', 'ground', {body_name!r}]")
            locs = [_floats(_child_text(p, "location"), 3, f"{what} {p.get('name')}") for p in points]
            values = {}
            for k in ("max_isometric_force", "optimal_fiber_length", "tendon_slack_length"):
                raw = _child_text(el, k)
                try:
                    values[k] = float(raw)
                except (TypeError, ValueError):
                    raise PatientFileError(f"{what}: {k} = {raw!r} is not a number") from None
            follows, gain = DEMER_COUPLING[key] if active_pulleys else (key, 0.0)
            found[key] = MuscleSpec(
                name=key, origin=locs[0] - offset, pulley=locs[1] - offset, insertion=locs[2],
                f_max_n=values["max_isometric_force"],
                optimal_fibre_length_m=values["optimal_fiber_length"],
                tendon_slack_length_m=values["tendon_slack_length"],
                pulley_follows=follows, pulley_gain=gain,
                source=f"{where}, muscle {el.get('name')}")
    missing = [m for m in MUSCLES if m not in found]
    if missing:
        raise PatientFileError(f"{where}: no {', '.join(missing)} muscle(s) on the {side} eye "
                               f"(expected e.g. {prefix}{OPENSIM_MUSCLE[missing[0]]})")
    # --- the globe: a wrap ellipsoid on the eye body
    wraps = list(body.iter("WrapEllipsoid")) + list(body.iter("WrapSphere"))
    if not wraps:
        raise PatientFileError(f"{where}: body {body_name!r} has no WrapEllipsoid or WrapSphere "
                               "giving the globe's size")
    w = wraps[0]
    if w.tag == "WrapSphere":
        semi = np.full(3, float(_child_text(w, "radius")))
    else:
        semi = _floats(_child_text(w, "dimensions"), 3, f"{w.get('name')} dimensions")
        if (np.any(_floats(_child_text(w, "xyz_body_rotation", "0 0 0"), 3, "rotation") != 0)
                and np.ptp(semi) > 0):
            raise PatientFileError(f"{where}: wrap ellipsoid {w.get('name')!r} is rotated; "
                                   "pineye's globe axes are the body axes")
    # the wrap object's translation is the globe's geometric centre relative to the joint
    centre = _floats(_child_text(w, "translation", "0 0 0"), 3, f"{w.get('name')} translation")
    mass = float(_child_text(body, "mass", "0.0075"))

    if wrapped:
        notes.append(f"wrapping of {', '.join(wrapped)} not stored in the patient file: pineye "
                     "wraps every muscle on the globe when loaded with paths='wrapped' "
                     "(--paths wrapped)")

    # --- orbital tissue
    laws, damped = {}, []
    for el in model.iter("ExpressionBasedCoordinateForce"):
        coord = _child_text(el, "coordinate")
        if coord in joint_coords:
            laws[coord] = _odd_cubic(_child_text(el, "expression", ""),
                                     f"{where}: tissue force {el.get('name')!r}")
            if "qdot" in (_child_text(el, "expression", "") or ""):
                damped.append(el.get("name"))
    if damped:
        notes.append(f"viscous terms of {', '.join(damped)} dropped (pineye is static)")
    tissue_law = "fick"
    bushing = next((el for el in model.iter("ExpressionBasedBushingForce")
                    if el.get("name") == body_name + LOG_TISSUE_SUFFIX), None)
    if not laws and bushing is not None:  # pineye's own export: the law on log R
        mx = _child_text(bushing, "Mx_expression", "") or ""
        found_k = re.match(r"^\(([0-9.eE+-]+)\*", mx), re.search(r"\+([0-9.eE+-]+)\*cube\(", mx)
        try:
            k1_, k3_ = float(found_k[0].group(1)), float(found_k[1].group(1))
        except (AttributeError, TypeError, ValueError):
            raise PatientFileError(f"{where}: cannot read the tissue law of {bushing.get('name')!r}") from None
        if (tuple(_child_text(bushing, f"{a}_expression", "") for a in ("Mx", "My", "Mz"))
                != log_tissue_expressions(k1_, k3_)):
            raise PatientFileError(f"{where}: {bushing.get('name')!r} is not pineye's orbital "
                                   "tissue law on log R")
        laws = {c: (k1_, k3_) for c in joint_coords}
        tissue_law = "log"
    if set(laws) != set(joint_coords):
        raise PatientFileError(
            f"{where}: orbital tissue forces on {sorted(laws)}; pineye needs an "
            f"ExpressionBasedCoordinateForce on each of {list(joint_coords)}")
    k = np.array([laws[c] for c in joint_coords])
    if np.ptp(k[:, 0]) > 1e-12 * abs(k[0, 0]) + 1e-18 or np.ptp(k[:, 1]) > 1e-12 * abs(k[0, 1]) + 1e-18:
        raise PatientFileError(f"{where}: tissue constants differ between coordinates {k.tolist()}; "
                               "pineye's orbital tissue has one k1 and one k3")
    notes.append("orbital tissue read per Fick coordinate (UPAT); pineye applies it to log R"
                 if tissue_law == "fick" else "orbital tissue on log R, as pineye's")
    notes.append("pulleys " + ("given pineye's Demer rule" if active_pulleys
                               else "fixed, as in the source model"))
    credits = _child_text(model, "publications") or _child_text(model, "credits") or ""
    muscles = tuple(found[m] for m in MUSCLES)
    moved = {m.name: float(radial_distance_to_surface(semi, m.insertion, centre))
             for m in muscles}
    moves = ", ".join(f"{k} {v * 1e3:+.3f} mm" for k, v in moved.items())
    if project_insertions:
        muscles = tuple(dataclasses.replace(m, insertion=np.asarray(
            project_radially(semi, m.insertion, centre))) for m in muscles)
        placed = ("Insertions projected radially onto the sclera (moved by the file's radial "
                  f"offsets from it: {moves}).")
    else:
        placed = ("Insertions kept where the source puts them (radial offsets from the sclera: "
                  f"{moves}).")
    spec = PatientSpec(
        name=name or model.get("name", "imported"),
        side=side,
        semi_axes_m=tuple(float(x) for x in semi),
        globe_centre_m=tuple(float(x) + 0.0 for x in centre),
        muscles=muscles,
        insertions="projected" if project_insertions else "kept",
        orbital_k_linear=float(k[0, 0]),
        orbital_k_cubic=float(k[0, 1]),
        globe_mass_kg=mass,
        description=(f"Imported from {where} ({side} eye): " + "; ".join(notes)
                     + ". " + placed),
        sources={"geometry": credits or where, "import": "pineye.interop.opensim.import_osim"},
    )
    urdf = to_urdf(spec)
    load_patient_text(urdf, where=f"patient imported from {where}")  # validate
    if out is not None:
        from ..outputs import write_text

        write_text(out, urdf, force, "patient file")
    return urdf


def insertion_offsets(source, side: str = "right") -> dict:
    """How far (m, radially, + outside) each insertion of a UPAT-style .osim (path or text)
    lies from the globe's sclera: what ``import_osim(..., project_insertions=True)`` moves
    each one by."""
    spec = parse_patient_xml(import_osim(source, side=side), "imported patient")
    semi, centre = np.asarray(spec.semi_axes_m), np.asarray(spec.globe_centre_m)
    return {m.name: float(radial_distance_to_surface(semi, m.insertion, centre))
            for m in spec.muscles}

