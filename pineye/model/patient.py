"""A patient: one URDF file <-> a Pinocchio model and an immutable JAX pytree.

The URDF holds the globe as the root link (loaded on a spherical joint), one
fixed link per insertion, and, in ``pineye:`` extension elements that Pinocchio's parser
ignores, what URDF cannot say: the globe's semi-axes and, when it is not the centre of
rotation, its geometric centre (optional ``centre_axial_m``, ``centre_vertical_m``,
``centre_horizontal_m`` on ``<pineye:globe>``, default 0: the globe frame's x, y, z, whose
origin is the joint; z is lateral in a right eye and nasal in a left one, see
:func:`mirrored`), each muscle's origin and pulley
(orbit-fixed, added to the model as frames on the universe), its mechanics and sources, the
active-pulley rule, and the orbital tissue stiffness. One file describes one patient.

Insertions must lie on the sclera. The reference geometry puts them 0.0-1.0 mm off a 12 mm
sphere, so the loader accepts an insertion whose radial distance from the sclera is at most
``INSERTION_TOLERANCE_M`` (1.5 mm: above the largest offset in the reference data, below
a tenth of the globe radius) and projects it radially (along the ray from the globe's
geometric centre) onto the surface; anything farther is an error. The projection is applied to the Pinocchio
frames too, so the model and the pytree describe the same eye. A file may instead keep its
insertions where it puts them (``<pineye:patient insertions="kept">``, what an import of an
OpenSim model writes so that both engines see the same attachment points): they are then
still checked against the tolerance but not moved, and a recession starts from the point
itself, on the globe's ellipsoid scaled through it (:func:`pineye.model.globe.recess_along_sclera`).
"""

from __future__ import annotations

import dataclasses
import math
import re
import xml.etree.ElementTree as ET
from xml.sax.saxutils import escape
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pinocchio as pin

from . import globe
from ..arrays import device_array
from .forcelaw import DEFAULT_FORCE_LAW, ForceLaw, make_force_law
from .objective import ActivationObjective, make_objective
from .paths import DEFAULT_PATHS, check_paths, primary_fibre_lengths, with_paths
from .muscle import ForceLengthCurves, load_curves
from ..errors import InputError, PatientFileError

MUSCLES: tuple[str, ...] = ("LR", "MR", "SR", "IR", "SO", "IO")
RECTI: tuple[str, ...] = ("LR", "MR", "SR", "IR")
NS = "urn:pineye:patient:1"
_P = "{%s}" % NS

from .physical import (CLEARANCE_GAZES_DEG, CLEARANCE_NEEDED_M, INSERTION_TOLERANCE_M,  # noqa: E402
                       GLOBE_CENTRE_OFFSET_MAX_M, ORBIT_CLEARANCE_M, ORBIT_EXTENT_M,
                       SEMI_AXIS_RANGE_M, field_clearances, physical_problems)

# The shipped patients are package data (pineye/data/patients/, also reachable as the
# checkout's urdf/ link): an installed wheel has them too.
# <pineye:globe> attributes of the geometric centre (globe frame x, y, z; m; default 0).
GLOBE_CENTRE_ATTRIBUTES = ("centre_axial_m", "centre_vertical_m", "centre_horizontal_m")
# <pineye:patient insertions=...>: projected onto the sclera at load (default), or kept
INSERTION_RULES = ("projected", "kept")
SHIPPED_PATIENTS_DIR = Path(str(resources.files("pineye.data").joinpath("patients")))
DEFAULT_PATIENT_FILE = SHIPPED_PATIENTS_DIR / "emmetropic.urdf"




@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Patient:
    """Everything the numerical core needs, as float64 arrays (SI units).

    Muscle arrays are indexed in the order of ``MUSCLES``. ``origin`` and ``pulley`` are in
    the head frame (orbit-fixed; ``pulley`` is the primary-gaze position), ``insertion`` in
    the globe frame, on the sclera. ``globe_centre`` is the offset of the globe's geometric
    centre (the centre of the semi-axes, about which muscles wrap) from the centre of rotation
    (the joint, the origin of both frames). ``pulley_coupling[i, j]`` is how much of muscle j's
    insertion antero-posterior shift muscle i's pulley follows (0 everywhere = fixed pulleys).
    ``side`` is +1 for a right eye, -1 for a left (mirrored in z). ``globe_centre`` is the
    globe's geometric centre (the centre of the sclera ellipsoid) in the globe frame, whose
    origin is the centre of rotation; zeros for a globe that turns about its centre.
    """

    semi_axes: jax.Array  # (3,) m: axial, vertical, horizontal
    globe_centre: jax.Array  # (3,) m: the sclera's geometric centre, globe frame (joint = 0)
    origin: jax.Array  # (6, 3) m
    pulley: jax.Array  # (6, 3) m
    insertion: jax.Array  # (6, 3) m
    # (6, 3) m, globe frame: where each straight path leaves the globe minus its insertion
    # (:attr:`path_anchor`); zero, so that the path follows its insertion wherever it is
    # put, unless a study holds a recessed path where it was (insertions.held_at)
    anchor_offset: jax.Array
    # (6,) m: the arc along the sclera from the anchor to the insertion a held path loses
    # (0 unless held_at holds a recessed path)
    held_arc: jax.Array
    f_max: jax.Array  # (6,) N
    optimal_fibre_length: jax.Array  # (6,) m
    tendon_slack_length: jax.Array  # (6,) m
    pulley_coupling: jax.Array  # (6, 6) dimensionless
    passive_scale: jax.Array  # () dimensionless
    orbital_k_linear: jax.Array  # () N·m/rad
    orbital_k_cubic: jax.Array  # () N·m/rad^3
    side: jax.Array  # () +1 right, -1 left
    curves: ForceLengthCurves
    law: ForceLaw  # the muscle force law (pineye.model.forcelaw): Hill or LTI
    objective: ActivationObjective  # the activation QP's tone target (pineye.model.objective)
    # the muscle paths, "straight" or "wrapped" (pineye.model.paths): a static field, so a
    # compiled function is traced once per choice
    paths: str = field(default="straight", metadata=dict(static=True))

    @property
    def path_anchor(self) -> jax.Array:
        """(6, 3) m, globe frame: where each straight path leaves the globe, the insertion
        plus ``anchor_offset`` (the insertion itself unless a path is held)."""
        return self.insertion + self.anchor_offset

    def replace(self, **changes) -> "Patient":
        return dataclasses.replace(self, **changes)

    def with_fixed_pulleys(self) -> "Patient":
        return self.replace(pulley_coupling=jnp.zeros_like(self.pulley_coupling))


@dataclass(frozen=True)
class MuscleSpec:
    """One muscle as a patient file states it (SI units)."""

    name: str
    origin: np.ndarray
    pulley: np.ndarray
    insertion: np.ndarray
    f_max_n: float
    optimal_fibre_length_m: float
    tendon_slack_length_m: float
    pulley_follows: str
    pulley_gain: float
    source: str = ""


@dataclass(frozen=True)
class PatientSpec:
    """A whole patient as a patient file states it (SI units); the input of :func:`to_urdf`."""

    name: str
    side: str
    semi_axes_m: tuple[float, float, float]
    muscles: tuple[MuscleSpec, ...]
    orbital_k_linear: float
    orbital_k_cubic: float
    passive_scale: float = 1.0
    globe_mass_kg: float = 0.0075
    description: str = ""
    sources: dict = field(default_factory=dict)
    # the globe's geometric centre in the globe frame (origin: the centre of rotation), m
    globe_centre_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # "projected": insertions moved radially onto the sclera at load; "kept": as the file says
    insertions: str = "projected"


@dataclass(frozen=True)
class PatientModel:
    """A loaded patient: the Pinocchio model, the JAX pytree and what the file said.

    ``insertion_projection_m`` is how far (m, radially) each insertion was moved onto the
    sclera at load time (zeros when the file keeps its insertions, ``spec.insertions``).
    """

    spec: PatientSpec
    model: pin.Model
    patient: Patient
    path: Path | None
    insertion_projection_m: np.ndarray
    pulleys: str = "active"

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def side(self) -> str:
        return self.spec.side


# ----------------------------------------------------------------------------- reading


# A number as XML Schema writes one (``xs:double``: digits, an optional fraction and exponent)
# or a non-finite word that is then refused as such. Python's float() also reads "1_000" and
# surrounding blanks, which no URDF reader accepts.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
                     r"|[+-]?(?:inf|infinity|nan)", re.IGNORECASE)


def _number(token: str) -> float:
    """float(token) for a token in the syntax above; ValueError otherwise."""
    if not _NUMBER.fullmatch(token):
        raise ValueError(f"not a number: {token!r}")
    return float(token)


def _floats(text: str | None, n: int, what: str) -> np.ndarray:
    try:
        vals = np.array([_number(t) for t in (text or "").split()], dtype=float)
    except ValueError:
        raise PatientFileError(f"{what}: {text!r} is not a list of numbers") from None
    if vals.shape != (n,) or not np.all(np.isfinite(vals)):
        raise PatientFileError(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals


def _attr_float(el: ET.Element, name: str, what: str, default: float | None = None) -> float:
    raw = el.get(name)
    if raw is None:
        if default is None:
            raise PatientFileError(f"{what}: missing attribute {name!r}")
        return default
    try:
        value = _number(raw.strip())
    except ValueError:
        raise PatientFileError(f"{what}: {name}={raw!r} is not a number") from None
    if not math.isfinite(value):
        raise PatientFileError(f"{what}: {name}={raw!r} is not finite")
    return value


# A pulley follows at most all of an insertion's shift (gain 1); a negative gain moves it
# the wrong way.
PULLEY_GAIN_RANGE = (0.0, 1.0)


def _pulley_gain(p: ET.Element, what: str) -> float:
    gain = _attr_float(p, "gain", f"{what} pulley", default=0.0)
    lo, hi = PULLEY_GAIN_RANGE
    if not lo <= gain <= hi:
        raise PatientFileError(f"{what}: pulley gain must be in [{lo:g}, {hi:g}], got {gain:g}")
    return gain


# The numeric attributes of the standard URDF elements (ROS URDF XML specification) and how
# many numbers each holds. Pinocchio's URDF parser (urdfdom) reports a value it cannot read on
# standard error and goes on with 0, so the loader checks them first.
URDF_NUMBERS = {
    "origin": {"xyz": 3, "rpy": 3}, "mass": {"value": 1},
    "inertia": dict.fromkeys(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), 1),
    "axis": {"xyz": 3}, "limit": dict.fromkeys(("lower", "upper", "effort", "velocity"), 1),
    "dynamics": dict.fromkeys(("damping", "friction"), 1), "box": {"size": 3},
    "cylinder": dict.fromkeys(("radius", "length"), 1), "sphere": {"radius": 1},
    "mesh": {"scale": 3}, "color": {"rgba": 4},
    "mimic": dict.fromkeys(("multiplier", "offset"), 1),
    "safety_controller": dict.fromkeys(("soft_lower_limit", "soft_upper_limit", "k_position",
                                        "k_velocity"), 1),
    "calibration": dict.fromkeys(("rising", "falling"), 1),
}


def _check_urdf_numbers(root: ET.Element, where: str) -> None:
    """Every numeric attribute of a standard URDF element holds its count of finite numbers
    (PatientFileError naming the element and attribute otherwise)."""
    for el in root.iter():
        for name, n in URDF_NUMBERS.get(el.tag, {}).items():  # namespaced tags: none
            if el.get(name) is not None:
                _floats(el.get(name), n, f"{where}: <{el.tag}> {name}")


def _fixed_link_offsets(root: ET.Element) -> dict[str, np.ndarray]:
    """Offsets (m) of links fixed to the globe link, from the URDF joints."""
    offsets = {}
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None or parent.get("link") != "globe":
            continue
        origin = joint.find("origin")
        # Only the position matters: an insertion frame's orientation does not change a
        # point force's moment.
        xyz = origin.get("xyz") if origin is not None else "0 0 0"
        offsets[child.get("link")] = _floats(xyz, 3, f"joint {joint.get('name')!r} origin")
    return offsets


def parse_patient_xml(text: str, where: str = "patient file") -> PatientSpec:
    """Read and validate the pineye content of a patient URDF (no Pinocchio yet)."""
    from ..inputs import parse_xml

    root = parse_xml(text, where, error=PatientFileError)  # no DTD, no entities
    if root.tag != "robot":
        raise PatientFileError(f"{where}: the root element must be <robot>, got <{root.tag}>")
    if root.find("link[@name='globe']") is None:
        raise PatientFileError(f"{where}: no <link name='globe'> (the rotating eye)")
    _check_urdf_numbers(root, where)

    pat = root.find(_P + "patient")
    side = pat.get("side", "right") if pat is not None else "right"
    if side not in ("right", "left"):
        raise PatientFileError(f"{where}: side must be 'right' or 'left', got {side!r}")
    insertions = pat.get("insertions", "projected") if pat is not None else "projected"
    if insertions not in INSERTION_RULES:
        raise PatientFileError(f"{where}: insertions must be one of {', '.join(INSERTION_RULES)}, "
                               f"got {insertions!r}")

    g = root.find(_P + "globe")
    if g is None:
        raise PatientFileError(f"{where}: missing <pineye:globe> (the globe's semi-axes)")
    semi = tuple(_attr_float(g, k, f"{where} <pineye:globe>") for k in
                 ("axial_m", "vertical_m", "horizontal_m"))
    centre = tuple(_attr_float(g, k, f"{where} <pineye:globe>", default=0.0) + 0.0
                   for k in GLOBE_CENTRE_ATTRIBUTES)
    offset = math.sqrt(sum(c * c for c in centre))
    if not offset <= GLOBE_CENTRE_OFFSET_MAX_M:
        raise PatientFileError(
            f"{where}: the globe's geometric centre is {offset * 1e3:.3g} mm from its centre of "
            f"rotation; at most {GLOBE_CENTRE_OFFSET_MAX_M * 1e3:g} mm is anatomical (check "
            "the units of centre_*_m: metres)")
    for axis, value in zip(("axial", "vertical", "horizontal"), semi):
        if not value > 0:
            raise PatientFileError(f"{where}: globe {axis} semi-axis must be positive, got {value} m")
        lo, hi = SEMI_AXIS_RANGE_M
        if not lo <= value <= hi:
            raise PatientFileError(
                f"{where}: globe {axis} semi-axis {value * 1e3:.2f} mm is outside the human "
                f"range {lo * 1e3:.0f}-{hi * 1e3:.0f} mm (check the units: metres)"
            )

    orbit = root.find(_P + "orbit")
    if orbit is None:
        raise PatientFileError(f"{where}: missing <pineye:orbit> (orbital tissue stiffness)")
    k1 = _attr_float(orbit, "k_linear", f"{where} <pineye:orbit>")
    k3 = _attr_float(orbit, "k_cubic", f"{where} <pineye:orbit>")
    if not (k1 >= 0 and k3 >= 0):
        raise PatientFileError(f"{where}: orbital stiffness must not be negative (k1={k1}, k3={k3})")
    passive = root.find(_P + "passive")
    passive_scale = _attr_float(passive, "scale", f"{where} <pineye:passive>") if passive is not None else 1.0
    if not passive_scale >= 0:
        raise PatientFileError(f"{where}: passive force scale must not be negative, got {passive_scale}")

    mass_el = root.find("link[@name='globe']/inertial/mass")
    mass = _attr_float(mass_el, "value", f"{where} globe mass") if mass_el is not None else 0.0075
    if not mass > 0:
        raise PatientFileError(f"{where}: the globe mass must be positive, got {mass} kg")

    offsets = _fixed_link_offsets(root)
    found: dict[str, MuscleSpec] = {}
    for el in root.findall(_P + "muscle"):
        name = el.get("name")
        what = f"{where}: muscle {name!r}"
        if name not in MUSCLES:
            raise PatientFileError(f"{what} is not one of {', '.join(MUSCLES)}")
        if name in found:
            raise PatientFileError(f"{where}: muscle {name} is defined twice")
        frame = el.get("insertion_frame", f"{name}_insertion")
        if frame not in offsets:
            raise PatientFileError(f"{what}: insertion link {frame!r} is not fixed to the globe link")
        o, p = el.find(_P + "origin"), el.find(_P + "pulley")
        if o is None or p is None:
            raise PatientFileError(f"{what}: needs <pineye:origin> and <pineye:pulley>")
        values = {}
        for key in ("f_max", "optimal_fibre_length", "tendon_slack_length"):
            values[key] = _attr_float(el, key, what)
            if not values[key] > 0:
                unit = "N" if key == "f_max" else "m"
                raise PatientFileError(f"{what}: {key} must be positive, got {values[key]} {unit}")
        follows = p.get("follows", name)
        if follows not in MUSCLES:
            raise PatientFileError(f"{what}: pulley follows unknown muscle {follows!r}")
        found[name] = MuscleSpec(
            name=name,
            origin=_floats(o.get("xyz"), 3, f"{what} origin"),
            pulley=_floats(p.get("xyz"), 3, f"{what} pulley"),
            insertion=offsets[frame],
            f_max_n=values["f_max"],
            optimal_fibre_length_m=values["optimal_fibre_length"],
            tendon_slack_length_m=values["tendon_slack_length"],
            pulley_follows=follows,
            pulley_gain=_pulley_gain(p, what),
            source=el.get("source", ""),
        )
    missing = [m for m in MUSCLES if m not in found]
    if missing:
        raise PatientFileError(f"{where}: missing muscle(s) {', '.join(missing)}")
    return PatientSpec(
        name=root.get("name", "patient"),
        side=side,
        semi_axes_m=semi,
        globe_centre_m=centre,
        muscles=tuple(found[m] for m in MUSCLES),
        insertions=insertions,
        orbital_k_linear=k1,
        orbital_k_cubic=k3,
        passive_scale=passive_scale,
        globe_mass_kg=mass,
        description=pat.get("description", "") if pat is not None else "",
        sources={el.get("key"): el.get("text", "") for el in root.findall(_P + "source")},
    )


def _check_geometry(spec: PatientSpec, where: str) -> np.ndarray:
    """Validate the geometry against the globe; return the radial insertion offsets (m)."""
    semi = np.asarray(spec.semi_axes_m)
    centre = np.asarray(spec.globe_centre_m, dtype=float)
    offsets = []
    for m in spec.muscles:
        d = float(globe.radial_distance_to_surface(semi, m.insertion, centre))
        if not abs(d) <= INSERTION_TOLERANCE_M:
            raise PatientFileError(
                f"{where}: {m.name} insertion is {d * 1e3:+.2f} mm from the sclera (radially); "
                f"insertions must lie within {INSERTION_TOLERANCE_M * 1e3:.1f} mm of it"
            )
        offsets.append(d)
        for label, point in (("origin", m.origin), ("pulley", m.pulley)):
            reach = float(np.linalg.norm(point))
            if not reach <= ORBIT_EXTENT_M:
                raise PatientFileError(
                    f"{where}: the {m.name} {label} is {reach * 1e3:.4g} mm from the globe "
                    f"centre, beyond the orbit ({ORBIT_EXTENT_M * 1e3:.0f} mm; check the "
                    "units: metres)")
            # An ellipsoid sweeps the orbit as it turns: the clearance over the field of gaze
            # the tool charts, not only in primary gaze (NaN counts as reached).
            clearances = field_clearances(semi, point, centre)
            shortfall = clearances - CLEARANCE_NEEDED_M
            k = int(np.argmin(shortfall))
            if not shortfall[k] >= 0:
                needed = CLEARANCE_NEEDED_M[k]
                h, v = CLEARANCE_GAZES_DEG[k]
                raise PatientFileError(
                    f"{where}: the globe reaches the {m.name} {label} (clearance "
                    f"{clearances[k] * 1e3:.2f} mm < {needed * 1e3:.1f} mm at gaze "
                    f"{h:+.0f} deg horizontal, {v:+.0f} deg vertical): the orbit-fixed points must "
                    "lie outside the globe"
                )
    return np.array(offsets)


def build_pinocchio_model(text: str, spec: PatientSpec) -> pin.Model:
    """Globe on a spherical joint, insertion frames projected onto the sclera, and orbit-fixed
    origin and pulley frames on the universe (looked up by name: ``LR_origin``, ...)."""
    model = pin.buildModelFromXML(text, pin.JointModelSpherical())
    semi = np.asarray(spec.semi_axes_m)
    centre = None if not any(spec.globe_centre_m) else np.asarray(spec.globe_centre_m)
    for m in spec.muscles:
        fid = model.getFrameId(f"{m.name}_insertion")
        frame = model.frames[fid]
        placement = frame.placement.copy()
        placement.translation = (np.asarray(globe.project_radially(semi, m.insertion, centre))
                                 if spec.insertions == "projected" else np.asarray(m.insertion))
        frame.placement = placement
        model.frames[fid] = frame
        for label, point in (("origin", m.origin), ("pulley", m.pulley)):
            model.addFrame(pin.Frame(f"{m.name}_{label}", 0, 0, pin.SE3(np.eye(3), point),
                                     pin.FrameType.OP_FRAME))
    return model


def patient_from_model(model: pin.Model, spec: PatientSpec, curves: ForceLengthCurves,
                       force_law: str = DEFAULT_FORCE_LAW, paths: str = DEFAULT_PATHS
                       ) -> Patient:
    """The JAX pytree, with every point read from the Pinocchio model's frames; the globe
    centre on the joint; the LTI law's reference lengths on straight paths, and on wrapped
    paths when the patient is loaded on them (else when it is switched to them:
    :func:`pineye.model.paths.with_paths`)."""

    def frame_point(name):
        return model.frames[model.getFrameId(name)].placement.translation.copy()

    coupling = np.zeros((6, 6))
    for i, m in enumerate(spec.muscles):
        coupling[i, MUSCLES.index(m.pulley_follows)] = m.pulley_gain
    origin = device_array([frame_point(f"{m}_origin") for m in MUSCLES])
    pulley = device_array([frame_point(f"{m}_pulley") for m in MUSCLES])
    insertion = device_array([frame_point(f"{m}_insertion") for m in MUSCLES])
    l_opt = np.array([m.optimal_fibre_length_m for m in spec.muscles], dtype=float)
    slack = np.array([m.tendon_slack_length_m for m in spec.muscles], dtype=float)
    patient = Patient(
        semi_axes=device_array(spec.semi_axes_m),
        globe_centre=device_array(spec.globe_centre_m),
        origin=origin,
        pulley=pulley,
        insertion=insertion,
        anchor_offset=device_array(np.zeros((6, 3))),
        held_arc=device_array(np.zeros(6)),
        f_max=device_array([m.f_max_n for m in spec.muscles]),
        optimal_fibre_length=device_array(l_opt),
        tendon_slack_length=device_array(slack),
        pulley_coupling=device_array(coupling),
        passive_scale=device_array(spec.passive_scale),
        orbital_k_linear=device_array(spec.orbital_k_linear),
        orbital_k_cubic=device_array(spec.orbital_k_cubic),
        side=device_array(1.0 if spec.side == "right" else -1.0),
        curves=curves,
        law=make_force_law(force_law, device_array(np.zeros(6))),  # its reference lengths follow
        objective=make_objective(),
        paths=check_paths(paths),
    )
    straight = primary_fibre_lengths(patient, "straight")
    patient = patient.replace(law=make_force_law(force_law, straight), paths="straight")
    return with_paths(patient, paths)  # on wrapped paths: their reference computed there


def _check_physical(patient: Patient, where: str) -> None:
    """The checks every patient passes (:func:`pineye.model.physical.physical_problems`), on
    the built pytree: the same rules as for perturbed and virtual patients."""
    problem = physical_problems(patient)[0]
    if problem is not None:
        raise PatientFileError(f"{where}: {problem}")


from ..choices import PULLEYS  # noqa: E402  ("active", "fixed"): following the gaze, or held


def _check_load_options(pulleys, curves, force_law, paths) -> None:
    """The loader's options checked at its boundary (InputError naming the one given)."""
    from ..checks import choice
    from .forcelaw import check_force_law

    choice(pulleys, "pulleys", PULLEYS)
    if curves is not None and not isinstance(curves, ForceLengthCurves):
        raise InputError("curves must be ForceLengthCurves (pineye.model.muscle.load_curves) "
                         f"or None, got {type(curves).__name__}")
    check_force_law(force_law)
    check_paths(paths)


def load_patient_text(text: str, *, where: str = "patient file", path: Path | None = None,
                      pulleys: str = "active", curves: ForceLengthCurves | None = None,
                      force_law: str = DEFAULT_FORCE_LAW, paths: str = DEFAULT_PATHS
                      ) -> PatientModel:
    """Validate a patient URDF given as text and build its model and pytree."""
    _check_load_options(pulleys, curves, force_law, paths)
    spec = parse_patient_xml(text, where)
    offsets = _check_geometry(spec, where)
    try:
        model = build_pinocchio_model(text, spec)
    except (RuntimeError, ValueError) as exc:
        raise PatientFileError(f"{where}: Pinocchio could not build the model: {exc}") from None
    patient = patient_from_model(model, spec, curves or load_curves(), force_law, paths)
    if pulleys == "fixed":
        patient = patient.with_fixed_pulleys()
    if spec.insertions == "kept":  # checked within the tolerance above, not moved
        offsets = np.zeros(len(MUSCLES))
        _check_physical(patient.replace(insertion=globe.project_radially(
            patient.semi_axes, patient.insertion, patient.globe_centre)), where)
    else:
        _check_physical(patient, where)
    return PatientModel(spec=spec, model=model, patient=patient, path=path,
                        insertion_projection_m=offsets, pulleys=pulleys)


def load_patient(path: str | Path | None = None, *, pulleys: str = "active",
                 curves: ForceLengthCurves | None = None,
                 force_law: str = DEFAULT_FORCE_LAW, paths: str = DEFAULT_PATHS
                 ) -> PatientModel:
    """Load a patient URDF (default: the bundled emmetropic right eye); ``force_law``:
    "lti" (default) or "hill" (:mod:`pineye.model.forcelaw`); ``paths``: "straight" or
    "wrapped" (:mod:`pineye.model.paths`)."""
    from ..checks import read_user_file, user_path

    _check_load_options(pulleys, curves, force_law, paths)  # before the file is read
    path = user_path(path, "patient file") if path is not None else DEFAULT_PATIENT_FILE
    text = read_user_file(path, "patient file", error=PatientFileError)
    return load_patient_text(text, where=f"patient file {path}", path=path, pulleys=pulleys,
                             curves=curves, force_law=force_law, paths=paths)


# ----------------------------------------------------------------------------- writing


def _attr(text: str) -> str:
    """Text made safe for an XML attribute value (quotes, ampersands, angle brackets)."""
    return escape(str(text), {'"': "&quot;"})


def _xyz(v) -> str:
    return " ".join(f"{float(c):.10g}" for c in v)


def _inertia(mass: float, semi: tuple[float, float, float]) -> tuple[float, float, float]:
    a, b, c = semi
    return mass * (b * b + c * c) / 5, mass * (a * a + c * c) / 5, mass * (a * a + b * b) / 5


def to_urdf(spec: PatientSpec) -> str:
    """The patient file for a spec (inverse of :func:`parse_patient_xml`)."""
    ixx, iyy, izz = _inertia(spec.globe_mass_kg, spec.semi_axes_m)
    a, b, c = spec.semi_axes_m
    offset = any(spec.globe_centre_m)
    centre_attrs = "".join(f' {k}="{v:.10g}"' for k, v in zip(GLOBE_CENTRE_ATTRIBUTES,
                                                               spec.globe_centre_m))
    lines = [
        '<?xml version="1.0"?>',
        "<!-- pineye patient file: one eye, SI units (m, N, N·m/rad). Head frame at the globe",
        "     centre: x anterior, y up, z lateral for a right eye. Generated by pineye; the",
        "     pineye: elements are ignored by URDF parsers and read by pineye.patient. -->",
    ] if not offset else [
        '<?xml version="1.0"?>',
        "<!-- pineye patient file: one eye, SI units (m, N, N·m/rad). Head frame at the centre",
        "     of rotation (the spherical joint); the globe's geometric centre is at the",
        "     <pineye:globe> centre_* offsets. x anterior, y up, z lateral for a right eye.",
        "     Generated by pineye; the pineye: elements are ignored by URDF parsers and read",
        "     by pineye.patient. -->",
    ]
    lines += [
        f'<robot name="{_attr(spec.name)}" xmlns:pineye="{NS}">',
        f'  <pineye:patient side="{spec.side}" description="{_attr(spec.description)}"'
        + (f' insertions="{spec.insertions}"' if spec.insertions != "projected" else "") + "/>",
    ]
    for key, text in spec.sources.items():
        lines.append(f'  <pineye:source key="{_attr(key)}" text="{_attr(text)}"/>')
    lines += [
        f'  <pineye:globe axial_m="{a:.10g}" vertical_m="{b:.10g}" horizontal_m="{c:.10g}"'
        + (centre_attrs if offset else "") + "/>",
        f'  <pineye:orbit k_linear="{spec.orbital_k_linear:.10g}" k_cubic="{spec.orbital_k_cubic:.10g}"/>',
        f'  <pineye:passive scale="{spec.passive_scale:.10g}"/>',
        '  <link name="globe">',
        "    <inertial>",
    ] + ([f'      <origin xyz="{_xyz(spec.globe_centre_m)}" rpy="0 0 0"/>'] if offset else []) + [
        f'      <mass value="{spec.globe_mass_kg:.10g}"/>',
        f'      <inertia ixx="{ixx:.6g}" iyy="{iyy:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/>',
        "    </inertial>",
        "  </link>",
    ]
    for m in spec.muscles:
        lines += [
            f'  <link name="{m.name}_insertion"/>',
            f'  <joint name="{m.name}_insertion_joint" type="fixed">',
            '    <parent link="globe"/>',
            f'    <child link="{m.name}_insertion"/>',
            f'    <origin xyz="{_xyz(m.insertion)}" rpy="0 0 0"/>',
            "  </joint>",
        ]
    for m in spec.muscles:
        lines += [
            f'  <pineye:muscle name="{m.name}" insertion_frame="{m.name}_insertion" '
            f'f_max="{m.f_max_n:.10g}" optimal_fibre_length="{m.optimal_fibre_length_m:.10g}" '
            f'tendon_slack_length="{m.tendon_slack_length_m:.10g}" source="{_attr(m.source)}">',
            f'    <pineye:origin xyz="{_xyz(m.origin)}"/>',
            f'    <pineye:pulley xyz="{_xyz(m.pulley)}" follows="{m.pulley_follows}" '
            f'gain="{m.pulley_gain:.10g}"/>',
            "  </pineye:muscle>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def mirrored(spec: PatientSpec) -> PatientSpec:
    """The other eye: every point mirrored in the lateral axis z (the globe's geometric centre
    too: an offset lateral in a right eye is +z, in a left eye -z)."""
    flip = np.array([1.0, 1.0, -1.0])
    muscles = tuple(dataclasses.replace(m, origin=m.origin * flip, pulley=m.pulley * flip,
                                        insertion=m.insertion * flip) for m in spec.muscles)
    side = "left" if spec.side == "right" else "right"
    x, y, z = spec.globe_centre_m
    centre = (x, y, -z + 0.0)  # + 0.0: no -0.0 for an unset offset
    return dataclasses.replace(spec, muscles=muscles, side=side, globe_centre_m=centre)
