r"""Version gazes by Hering's law: the innervation that holds each target in the healthy twin,
the equilibrium it gives the patient's eye, and the deviation in each gaze.

**Target gazes.** A gaze position is given by Fick angles (h, v) in degrees, head-referenced:
h > 0 toward the patient's right, v > 0 up. For an eye of side s (+1 right, -1 left) its
abduction angle is :math:`\theta = s\,h` and its gaze direction in the eye's head frame (x
anterior, y up, z lateral) is :math:`g = (\cos v \cos\theta,\ \sin v,\ \cos v \sin\theta)`,
so that the Fick angles of g are exactly (θ, v). The target *rotation* is the
Listing-compatible one: the rotation carrying the primary line of sight e_x onto g about an
axis in Listing's plane (the y-z plane, perpendicular to the primary line of sight),
:math:`R_t = \exp(\widehat{w})`, :math:`w = \arccos(g_x)\; (e_x \times g)/|e_x \times g|`.
Its Fick torsion is not zero in oblique gazes (Listing's "false torsion"); deviations are
measured against it, so a healthy eye shows zero torsional deviation.

**Hering's law, with the fellow eye as the healthy twin (a stated simplification).** The
healthy fellow eye fixes the target. Its innervation is the activation vector that holds it
there, :math:`a_t = a^*(R_t)` from :func:`pineye.activation.activations_holding_gaze` with the
planning alpha and tone; by Hering's law the same innervation reaches the patient's eye. The
fellow eye is modelled as the *healthy twin* of the patient's eye: the same patient model
without pathology (nominal F_max, no surgery), on the same side, driven to the same abduction
angle. A real left fellow eye is the mirror image of the right eye, and its yoke muscles
(right LR / left MR, right SR / left IO, ...) are different muscles; equating their
activations literally would make even a healthy pair of model eyes diverge, because the six
muscles have different geometry and strength. The twin simplification is the statement that
the central command for a gaze is the one a healthy version of the patient's own eye needs:
it is exact for a healthy patient (zero deviation in every gaze) and attributes every
deviation to the pathology and the surgery.

The patient's eye receives a_t and settles where its net torque vanishes,
:math:`R_p = \mathrm{equilibrium}(a_t, p_{patient}, R_0 = R_t)` (Newton, warm-started from the
target). Its deviation in that gaze is the difference of Fick angles, clinical signs (+
horizontal = exo, i.e. abducted; + vertical = hyper; + torsion = excyclo):
:math:`\Delta = \mathrm{fick}(R_p) - \mathrm{fick}(R_t)`, reported in degrees and as
PD = 100 tan(Δ) for the horizontal and vertical components.

**Two operated eyes** (bilateral surgery): when both eyes carry pathology, each is driven by
its own healthy twin's innervation and the deviation reported is the relative one between the
visual axes: horizontal and torsional angles add (exo of either eye widens the angle),
vertical = patient-eye elevation minus fellow-eye elevation (+ = the charted eye is hyper).
A fellow eye is computed in its own model's frame at its own abduction angle: head-right gaze
is the patient's right eye's abduction and the fellow left eye's adduction (a right-eye model
file may stand for the left fellow eye: mirror images give the same clinical-sign numbers).

**The eye's own position** (a comitant eye under the "position" rule,
:mod:`pineye.model.innervation`): its cyclovertical muscles receive the twin's command for
the eye's own orbital position, which depends on that command. :func:`own_position_gaze`
solves the fixed point: with c the command of the gaze (+ offset), :math:`L(h, v)` the
Listing rotation and :math:`a^*(R)` the twin's activations holding R,

.. math:: R_0 = \mathrm{eq}(c, R_c), \qquad
          R_{n+1} = \mathrm{eq}\big(\mathrm{compose}(c, a^*(L(h(R_n), v))),\ L(h(R_n), v)\big),

h(R) the eye's abduction (rad), v the command's elevation, compose the horizontal recti's
share of c with the cyclovertical muscles' of :math:`a^*`. It stops when the step
:math:`\max_i |\mathrm{fick}(R_{n+1}) - \mathrm{fick}(R_n)|_i` (rad) is at most
``TOLERANCES.own_position_rad``, within ``TOLERANCES.own_position_max_iterations`` steps (the
map contracts by about 0.05 per step: 8 steps from 0.26 rad to 4e-10 rad for 25 PD of
exotropia after surgery). It is the one implementation, pure JAX (a ``lax.while_loop``),
vmapped here over the gazes of a table and by :mod:`pineye.surgery.uncertainty` over drawn
eyes.

Numerics: the activations for each gaze are a proxsuite QP solved in numpy (one per gaze);
the equilibrium of one gaze is one jitted function, vmapped over a fixed-size batch of gazes
(padded, so that one compilation serves every table and chart). The own-position iteration's
QPs are the JAX box QP (:func:`pineye.solvers.boxqp.gaze_activations`, KKT-checked: it
agrees with proxsuite to ~1e-13), inside one compiled program per batch.
"""


from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import exported
from ..arrays import device_array
from ..errors import InputError, NoSolutionError, Status
from ..model.patient import Patient
from ..model.innervation import DEFAULT_COMMAND_RULE, composed_command
from ..model.rotations import exp_so3, fick_from_rotation
from ..units import pd_from_rad
from ..solving import TOLERANCES, SolverResult, first_status
from .activation import activations_holding_gaze
from .boxqp import gaze_activations
from .equilibrium import equilibrium, equilibrium_deviation, equilibrium_without_tangent

GAZE_BATCH = 9  # gazes per compiled call (the nine diagnostic positions fill one batch)
DEFAULT_LATERAL_DEG = 25.0
MAX_GAZE_DEG = 45.0  # beyond the oculomotor range this static model is meant for


# ----------------------------------------------------------------------------- positions


@dataclass(frozen=True)
class GazePosition:
    """A target gaze: Fick angles in degrees, head-referenced (+h = patient's right, +v = up)."""

    name: str
    horizontal_deg: float
    vertical_deg: float


def nine_gaze_positions(lateral_deg: float = DEFAULT_LATERAL_DEG,
                        vertical_deg: float | None = None) -> tuple[GazePosition, ...]:
    """The nine diagnostic positions: primary, right, left, up, down and the four obliques,
    at ``lateral_deg`` horizontally and ``vertical_deg`` (default: the same) vertically."""
    h = check_gaze_angle(lateral_deg, "lateral gaze angle")
    v = h if vertical_deg is None else check_gaze_angle(vertical_deg, "vertical gaze angle")
    return (
        GazePosition("primary", 0.0, 0.0),
        GazePosition("right", h, 0.0),
        GazePosition("left", -h, 0.0),
        GazePosition("up", 0.0, v),
        GazePosition("down", 0.0, -v),
        GazePosition("up-right", h, v),
        GazePosition("up-left", -h, v),
        GazePosition("down-right", h, -v),
        GazePosition("down-left", -h, -v),
    )


def check_gaze_angle(value, what: str) -> float:
    """A gaze angle (deg) in (0, MAX_GAZE_DEG], or InputError naming it."""
    from ..checks import number

    return number(value, what, 0.0, MAX_GAZE_DEG, lo_open=True, unit="deg")


def listing_rotation(abduction_rad: float, elevation_rad: float, side: float = 1.0) -> np.ndarray:
    """The Listing-compatible rotation (3, 3) whose gaze has Fick angles (abduction,
    elevation) in rad, clinical signs, for an eye of side +1 (right) / -1 (left).

    The angles must be finite and within +-pi/2 rad (a gaze beyond 90 deg is not a gaze);
    anything else raises InputError."""
    from ..checks import number

    half = math.pi / 2
    abduction_rad = number(abduction_rad, "abduction (rad)", -half, half)
    elevation_rad = number(elevation_rad, "elevation (rad)", -half, half)
    side = number(side, "side (+1 right, -1 left)")
    if side not in (1.0, -1.0):
        raise InputError(f"side must be +1 (right eye) or -1 (left eye), got {side:g}")
    return np.asarray(_jit_listing(device_array(abduction_rad), device_array(elevation_rad),
                                   device_array(side)))


def listing_rotation_to(gaze):
    r"""The Listing rotation taking the primary line of sight e_x to the unit vector ``gaze``
    (3,), pure JAX: :math:`R = \exp(\hat w)`, :math:`w = \arccos(g_x)\,(e_x \times g)/|e_x
    \times g|` (module docstring), with the limit :math:`w = e_x \times g` at primary gaze so
    that derivatives stay finite there."""
    g = gaze
    axis = jnp.array([0.0, -g[2], g[1]])  # e_x x g: lies in Listing's plane
    s2 = jnp.dot(axis, axis)
    small = s2 < 1e-30
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    factor = jnp.where(small, 1.0, jnp.arctan2(s, g[0]) / s)
    return exp_so3(factor * axis)


def listing_rotation_array(abduction_rad, elevation_rad, side):
    """The rotation of :func:`listing_rotation` as pure JAX, unchecked and differentiable in
    the angles (rad): :func:`listing_rotation_to` of the gaze direction."""
    c = jnp.cos(elevation_rad)
    return listing_rotation_to(jnp.array([c * jnp.cos(abduction_rad), jnp.sin(elevation_rad),
                                          side * c * jnp.sin(abduction_rad)]))


_jit_listing = jax.jit(listing_rotation_array)


def gaze_axis(component: str, side):
    r"""The head-frame unit axis (3,) about which an eye of ``side`` (+1 right, -1 left) turns
    toward abduction (``"horizontal"``: :math:`-s\,e_y`, since a +y rotation adducts a right
    eye) or elevation (``"vertical"``: :math:`+e_z` for either eye); the axes of
    :func:`listing_rotation_array` at primary gaze. A torque's component along it is the
    abducting (elevating) torque, N·m, clinical sign."""
    if component == "horizontal":
        return jnp.array([0.0, -1.0, 0.0]) * side
    if component == "vertical":
        return jnp.array([0.0, 0.0, 1.0])
    raise InputError(f"gaze axis: component must be 'horizontal' or 'vertical', got {component!r}")


# ----------------------------------------------------------------------------- compiled core


def clinical_fick(R, side):
    """The Fick angles (3,) of rotation R in rad with clinical signs, pure JAX: horizontal
    + = abduction and torsion + = extorsion for either eye (``side`` +1 right, -1 left),
    vertical + = elevation. A deviation is the eye's minus its target's."""
    return jnp.array([side, 1.0, side]) * fick_from_rotation(R)


def _gaze_response(R_target, activations, patient):
    """One gaze: the eye's equilibrium under ``activations`` warm-started from the target,
    and (eye, target) Fick angles in rad with clinical signs."""
    eq = equilibrium(activations, patient, R_target)
    eye = clinical_fick(eq.rotation, patient.side)
    target = clinical_fick(R_target, patient.side)
    return eye, target, eq.converged & eq.stable, eq.residual_nm


#: the batched gazes, exported where the command line enables it (pineye.exported)
_gaze_batch = exported.program(jax.vmap(_gaze_response, in_axes=(0, 0, None)), "gaze_batch")
_fick = jax.jit(fick_from_rotation)
# Up to this many gazes (what lateral incomitance needs: primary, right, left) are solved one
# by one, with the single-gaze equilibrium (solvers.equilibrium.equilibrium_deviation) or
# own-position solve (own_position_one), which compile in a fraction of a batch's time;
# larger sets use the batch (GAZE_BATCH a call).
SINGLE_GAZE_MAX = 3


def _eye_gaze_angles_one_by_one(targets, activations, patient):
    s = float(patient.side)
    eyes, tgts, oks = [], [], []
    for R, a in zip(targets, activations):
        eq, angles = equilibrium_deviation(device_array(a), patient, device_array(R))
        eyes.append(np.asarray(angles))
        tgts.append(np.array([s, 1.0, s]) * np.asarray(_fick(device_array(R))))
        eq = jax.device_get(eq)  # the status read on the host: no program per comparison
        oks.append(bool(eq.converged) and bool(eq.stable))
    return np.stack(eyes), np.stack(tgts), np.array(oks)


def gaze_batches(*arrays):
    """The arrays (each with the gazes on its leading axis, n) in chunks of GAZE_BATCH, the
    last padded by repeating its last gaze, so that every compiled call has one batch shape;
    the caller keeps the first n results."""
    arrays = [np.asarray(x, dtype=float) for x in arrays]
    pad = (-arrays[0].shape[0]) % GAZE_BATCH
    if pad:
        arrays = [np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) for x in arrays]
    for k in range(0, arrays[0].shape[0], GAZE_BATCH):
        yield tuple(jnp.asarray(x[k:k + GAZE_BATCH]) for x in arrays)


def eye_gaze_angles(targets, activations, patient, what: str = "eye",
                    batched: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) Fick angles (n, 3) in rad, clinical signs, for n target rotations
    (n, 3, 3) and innervations (n, 6). Raises PineyeError for a gaze with no stable
    equilibrium or a non-finite result. ``batched``: vmapped batches (default for more than
    SINGLE_GAZE_MAX gazes) or one jitted solve per gaze; both give the same numbers."""
    targets = np.asarray(targets, dtype=float)
    activations = np.asarray(activations, dtype=float)
    n = targets.shape[0]
    if batched is None:
        batched = n > SINGLE_GAZE_MAX
    if not batched:
        eye, tgt, ok = _eye_gaze_angles_one_by_one(targets, activations, patient)
        return _checked(eye, tgt, ok, what)
    eyes, tgts, oks = [], [], []
    for batch_targets, batch_activations in gaze_batches(targets, activations):
        e, t, ok, _ = _gaze_batch(batch_targets, batch_activations, patient)
        eyes.append(np.asarray(e))
        tgts.append(np.asarray(t))
        oks.append(np.asarray(ok))
    eye = np.concatenate(eyes)[:n]
    tgt = np.concatenate(tgts)[:n]
    ok = np.concatenate(oks)[:n]
    return _checked(eye, tgt, ok, what)


def _checked(eye, tgt, ok, what):
    if not np.all(ok) or not np.all(np.isfinite(eye)):
        bad = int(np.flatnonzero(~ok | ~np.all(np.isfinite(eye), axis=1))[0])
        h, v = np.degrees(tgt[bad, :2])
        raise NoSolutionError(
            f"the {what} has no stable equilibrium under the innervation of the gaze "
            f"({h:+.0f} deg abduction, {v:+.0f} deg elevation) in this model",
            status=Status.UNSTABLE, solver="equilibrium", value=(float(h), float(v)))
    return eye, tgt


# ----------------------------------------------------------------------------- own position


class OwnPositionInfo(NamedTuple):
    r"""The own-position solve's extras (``aux`` of :func:`own_position_gaze`'s
    :class:`~pineye.solving.SolverResult`, whose ``value`` is the eye's rotation (3, 3),
    read also as ``rotation``, and whose ``residual`` is the last step's change of gaze
    :math:`\max_i |\Delta\,\mathrm{fick}_i|` in rad, read also as ``step_rad``)."""

    fick_rad: jax.Array  # (3,) the eye's Fick angles at ``value``, clinical signs (rad)
    equilibrium_status: jax.Array  # the Status code of the last inner equilibrium
    qp_ok: jax.Array  # every own-position QP passed its KKT test
    innervation_residual_nm: jax.Array  # largest |A a + b| the twin's QPs left (N·m)
    value_name = "rotation"
    residual_name = "step_rad"


def own_position_gaze(healthy, eye, alpha, tone, command, start, elevation_rad) -> SolverResult:
    r"""The eye's gaze with its cyclovertical muscles on its own position's command (module
    docstring): ``command`` (6,) the command of the gaze (+ offset), ``start`` (3, 3) the
    rotation the first equilibrium starts from (the command's gaze), ``elevation_rad`` the
    command's elevation (rad); ``healthy`` the twin whose QP (``alpha``, ``tone``) gives the
    own position's command, ``eye`` the eye as it is. Pure JAX (``jit``/``vmap``).

    A :class:`~pineye.solving.SolverResult` (aux :class:`OwnPositionInfo`): ``iterations``
    the fixed-point steps after the first equilibrium; status CONVERGED (step at most
    ``TOLERANCES.own_position_rad``), INNER_FAILED (an equilibrium not CONVERGED, i.e. not
    converged or unstable, or a QP failing its KKT test; ``aux.equilibrium_status`` says
    which equilibrium status), MAX_ITERATIONS (``TOLERANCES.own_position_max_iterations``
    steps) or DIVERGED (a non-finite gaze).

    Own loop rather than optimistix.FixedPointIteration (on the abduction h, the only part of
    the iterate the map reads): the loop stops at an inner failure and reports which (a
    library fixed point iterates on through a diverged equilibrium or a failed QP and
    returns no inner status). Measured (benchmarks/optimistix_equilibrium.py, the nine gazes
    of 25 PD exotropia vmapped, one process each, shared 2-core machine): it compiles in about
    two thirds of the library's time (10.1-10.6 s against 15.4-16.2 s in three runs; equal
    in one earlier run), runs warm in the same time within noise (1.4-2.1 ms against
    1.5 ms), to the same gaze (2e-11 rad)."""
    s = healthy.side
    converged = jnp.int32(int(Status.CONVERGED))

    def cond(state):
        _, angles, k, step, eq_status, qp_ok, _ = state
        return (~(step <= TOLERANCES.own_position_rad)
                & (k <= TOLERANCES.own_position_max_iterations)
                & (eq_status == converged) & qp_ok & jnp.all(jnp.isfinite(angles)))

    def body(state):
        # One evaluation site: pass 0 is R_0 (the command itself from ``start``; the QP it
        # also evaluates is discarded), pass n > 0 the step to R_n; a second copy of the
        # equilibrium for R_0 before the loop would double the compiled program.
        R, angles, k, _, _, qp_ok, worst = state
        first = k == 0
        Ro = listing_rotation_array(angles[0], elevation_rad, s)
        A, b, own, own_ok, _ = gaze_activations(healthy, alpha, tone, Ro)
        e = equilibrium_without_tangent(jnp.where(first, command, composed_command(command, own)),
                                        eye, jnp.where(first, start, Ro))
        moved = clinical_fick(e.rotation, s)
        step = jnp.where(first, jnp.inf, jnp.max(jnp.abs(moved - angles)))
        worst = jnp.where(first, worst, jnp.maximum(worst, jnp.max(jnp.abs(A @ own + b))))
        return e.rotation, moved, k + 1, step, e.status, qp_ok & (own_ok | first), worst

    init = (start, clinical_fick(start, s), jnp.asarray(0, dtype=jnp.int32),
            jnp.asarray(jnp.inf), converged, jnp.asarray(True), jnp.asarray(0.0))
    R, angles, k, step, eq_status, qp_ok, worst = jax.lax.while_loop(cond, body, init)
    status = first_status((~jnp.all(jnp.isfinite(angles)), Status.DIVERGED),
                          ((eq_status != converged) | ~qp_ok, Status.INNER_FAILED),
                          (~(step <= TOLERANCES.own_position_rad), Status.MAX_ITERATIONS))
    return SolverResult(R, status, k - 1, step, OwnPositionInfo(angles, eq_status, qp_ok, worst))


#: :func:`own_position_gaze` over a batch of gazes (command, start, elevation: leading axis)
#: of one eye, exported where the command line enables it (pineye.exported)
own_position_batch = exported.program(
    jax.vmap(own_position_gaze, in_axes=(None, None, None, None, 0, 0, 0)), "own_position_batch")
#: :func:`own_position_gaze` for one gaze: what up to SINGLE_GAZE_MAX gazes (a lateral
#: incomitance: primary, right, left) are solved with. Measured (2-core machine, one process
#: each): it traces in 0.4 s and compiles in 2.2-2.3 s where the batch of GAZE_BATCH traces in
#: 0.8-0.9 s and compiles in 4.9-5.0 s (its while loops are vmapped: every step of every inner
#: loop runs under a batched predicate), and a gaze takes 0.17-0.26 ms warm against 0.95-1.1
#: ms a batch: the first ``pineye plan`` of a comitant eye compiles 3 s less. Compiled at
#: -O1 (exported.FIRST_USE_OPTIONS: 3.34-3.38 s against 3.96-4.36 s in a slower hour, the
#: same warm time within noise).
own_position_one = exported.program(own_position_gaze, "own_position_gaze",
                                    compiler_options=exported.FIRST_USE_OPTIONS)


def prepare_single_gazes(patient: Patient) -> None:
    """Run once, at primary gaze and for ``patient``'s argument structure, the programs that
    solve gazes one by one (:data:`own_position_one`, and the single-gaze equilibrium and
    Fick angles of :func:`eye_gaze_angles`): what compiles them (or loads them from the
    caches the command line enables), so that a later call of the same structure, such as a
    plan's lateral incomitance, runs at once. The results are discarded; any patient of the
    same structure (muscles, force law, paths) serves."""
    R = listing_rotation(0.0, 0.0, float(patient.side))
    command = np.full(6, 0.2)  # any innervation: only the structure matters
    own_position_one.on_host(*one_gaze_arguments(patient, patient, 1e-3, 0.2, command, R, 0.0))
    jax.block_until_ready((equilibrium_deviation(device_array(command), patient,
                                                 device_array(R)), _fick(device_array(R))))


def one_gaze_arguments(healthy, eye, alpha, tone, command, start, elevation_rad) -> tuple:
    """The arguments of :data:`own_position_one` for one gaze, as every caller passes them
    (float64 device arrays: one argument structure, one compiled program)."""
    return (healthy, eye, *(device_array(x) for x in (alpha, tone, command, start,
                                                      elevation_rad)))


def own_position_angles(e, commands, starts, elevation_rad, alpha: float, tone: float,
                        batched: bool | None = None):
    """The Fick angles (n, 3) rad, clinical signs, of eye ``e`` (an :class:`EyeInVersion`)
    at its own position (:func:`own_position_gaze`) under ``commands`` (n, 6) from
    ``starts`` (n, 3, 3) at elevations (n,) rad, and the largest torque (N·m) the twin's
    own-position QPs left. Solved in batches of GAZE_BATCH (padded), or gaze by gaze
    (``batched`` False; the default for at most SINGLE_GAZE_MAX gazes); the same numbers
    either way. Raises :class:`~pineye.errors.NoSolutionError` carrying the status of a gaze
    without an answer (the inner equilibrium's for a gaze with no stable equilibrium)."""
    elevation_rad = np.asarray(elevation_rad, dtype=float)
    n = elevation_rad.shape[0]
    if batched is None:
        batched = n > SINGLE_GAZE_MAX
    if batched:
        batches = gaze_batches(commands, starts, elevation_rad)
        parts = [jax.device_get(own_position_batch(e.healthy, e.eye, jnp.asarray(alpha),
                                                   jnp.asarray(tone), *batch))
                 for batch in batches]
    else:  # one gaze a call, each result given a leading axis of one, as a batch of one
        parts = [jax.tree.map(lambda x: np.asarray(x)[None], own_position_one.on_host(
            *one_gaze_arguments(e.healthy, e.eye, alpha, tone, *gaze)))
            for gaze in zip(commands, starts, elevation_rad)]
    status = np.concatenate([np.asarray(r.status) for r in parts])[:n]
    angles = np.concatenate([np.asarray(r.fick_rad) for r in parts])[:n]
    if np.any(status != int(Status.CONVERGED)):
        bad = int(np.flatnonzero(status != int(Status.CONVERGED))[0])
        size = GAZE_BATCH if batched else 1
        r = parts[bad // size]
        i = bad % size
        code = Status(int(status[bad]))
        h, v = np.degrees(angles[bad, 0]), np.degrees(elevation_rad[bad])
        inner = Status(int(np.asarray(r.equilibrium_status)[i]))
        if code == Status.INNER_FAILED and inner != Status.CONVERGED:
            raise NoSolutionError(
                f"the {e.role} eye has no stable equilibrium under the innervation of its own "
                f"position ({h:+.0f} deg abduction, {v:+.0f} deg elevation) in this model",
                status=inner, solver="equilibrium", value=(float(h), float(v)))
        raise NoSolutionError(
            f"the {e.role} eye's own-position iteration {code.message} at ({h:+.0f} deg "
            f"abduction, {v:+.0f} deg elevation): last step {float(np.asarray(r.residual)[i]):.2e}"
            f" rad after {int(np.asarray(r.iterations)[i])} steps (tolerance "
            f"{TOLERANCES.own_position_rad:g} rad)", status=code, solver="own_position",
            value=(float(h), float(v)), bound=TOLERANCES.own_position_rad)
    residual = max(float(np.max(np.asarray(r.innervation_residual_nm))) for r in parts)
    return angles, residual


# ----------------------------------------------------------------------------- eyes


@dataclass(frozen=True)
class Innervation:
    """Activations of the healthy twin holding each target (rows: gazes)."""

    abduction_deg: np.ndarray  # (n,) the healthy twin's abduction angle of each target
    elevation_deg: np.ndarray  # (n,)
    targets: np.ndarray  # (n, 3, 3) Listing rotations of the twin
    activations: np.ndarray  # (n, 6)
    residual_torque_nm: np.ndarray  # (n, 3): torque the QP leaves at the target


def innervation(healthy: Patient, abduction_deg, elevation_deg, *, alpha: float, tone: float,
                solver: str = "proxsuite") -> Innervation:
    """The activations that hold the healthy eye at each (abduction, elevation) target (deg),
    by the planning QP (same alpha and tone)."""
    side = float(healthy.side)
    abd = np.asarray(abduction_deg, dtype=float)
    ele = np.asarray(elevation_deg, dtype=float)
    targets = np.stack([listing_rotation(math.radians(h), math.radians(v), side)
                        for h, v in zip(abd, ele)])
    acts, res = [], []
    for R in targets:
        r = activations_holding_gaze(device_array(R), healthy, alpha=alpha, tone=tone,
                                     solver=solver)
        acts.append(r.activations)
        res.append(r.residual_torque_nm)
    return Innervation(abd, ele, targets, np.asarray(acts), np.asarray(res))


@dataclass(frozen=True)
class EyeInVersion:
    """One eye in a version movement: the eye as it is (pathology, surgery) and the healthy
    twin whose innervation drives it. ``head_sign`` maps head-referenced horizontal gaze to
    this eye's abduction: +side for the patient's eye, -side for the fellow eye computed in
    the patient-eye frame (the mirrored gaze). ``role`` is "patient" or "fellow"."""

    eye: Patient
    healthy: Patient
    head_sign: float
    role: str = "patient"
    # Comitant (innervational) pathology: the eye receives the healthy twin's command for
    # its gaze plus this many degrees of abduction (pineye.surgery.pathology).
    offset_deg: float = 0.0
    # How the offset enters: "gaze" (the default: the command for gaze + offset) or
    # "constant" (the command for gaze plus the constant innervation offset
    # a(offset) - a(primary) of primary gaze, clipped to [0, 1]); compared in
    # pineye.studies.comitance.
    offset_kind: str = "gaze"
    # Comitant vertical offset: degrees of elevation added to the command's gaze (hyper +;
    # fitted from a measured field by pineye.surgery.fit), with offset_kind "gaze".
    vertical_offset_deg: float = 0.0
    # The cyclovertical muscles' share (pineye.model.innervation): "position" (the default:
    # the twin's command for the eye's own orbital position at the target's elevation) or
    # "gaze" (the command of the gaze + offset for all six muscles).
    command_rule: str = DEFAULT_COMMAND_RULE


def eye_in_version(e: EyeInVersion, h, v, cache: InnervationCache):
    """(eye Fick angles (n, 3) rad clinical signs, targets (n, 3, 3), largest QP residual
    N·m) of eye ``e`` at head-referenced gazes (deg): its command by
    :func:`eye_command`, with, under the "position" rule, the cyclovertical share solved
    to the eye's own orbital position (:func:`own_position_angles`, the fixed point of
    :func:`own_position_gaze`; :mod:`pineye.model.innervation`)."""
    start, acts, targets, residual = eye_command(e, h, v, cache)
    if (e.command_rule == "gaze" or e.offset_kind == "constant"
            or not (e.offset_deg or e.vertical_offset_deg)):  # only a comitant eye's offset
        eye, _ = eye_gaze_angles(start, acts, e.eye, what=f"{e.role} eye")
        return eye, targets, residual
    elevation = np.radians(np.asarray(v, dtype=float) + e.vertical_offset_deg)
    eye, own_residual = own_position_angles(e, acts, start, elevation, cache.alpha, cache.tone)
    return eye, targets, max(residual, own_residual)


@dataclass(frozen=True)
class VersionAngles:
    """Deviation angles (rad, clinical signs) of a set of gazes; per eye and relative."""

    positions: tuple[GazePosition, ...]
    relative_rad: np.ndarray  # (n, 3) horizontal (exo +), vertical (charted eye hyper +), torsion
    per_eye_rad: dict  # role -> (n, 3) that eye's own deviation from its target
    eye_fick_rad: dict  # role -> (n, 3) that eye's Fick angles (clinical signs)
    max_innervation_residual_nm: float


class InnervationCache:
    """Healthy-twin innervations, computed once per (twin, gaze) and reused (the QP does not
    depend on the pathology or the surgery, only on the healthy eye and the target)."""

    def __init__(self, alpha: float, tone: float, solver: str = "proxsuite"):
        self.alpha = float(alpha)
        self.tone = float(tone)
        self.solver = solver
        self._store: dict = {}

    def get(self, healthy: Patient, abduction_deg, elevation_deg) -> Innervation:
        keys = [(id(healthy), round(float(h), 9), round(float(v), 9))
                for h, v in zip(abduction_deg, elevation_deg)]
        missing = [(k, h, v) for k, h, v in zip(keys, abduction_deg, elevation_deg)
                   if k not in self._store]
        if missing:
            got = innervation(healthy, [m[1] for m in missing], [m[2] for m in missing],
                              alpha=self.alpha, tone=self.tone, solver=self.solver)
            for i, (k, _, _) in enumerate(missing):
                self._store[k] = (healthy, got.targets[i], got.activations[i],
                                  got.residual_torque_nm[i])
        rows = [self._store[k] for k in keys]
        return Innervation(np.asarray(abduction_deg, float), np.asarray(elevation_deg, float),
                           np.stack([r[1] for r in rows]), np.stack([r[2] for r in rows]),
                           np.stack([r[3] for r in rows]))


def eye_command(e: EyeInVersion, horizontal_deg, vertical_deg, cache: InnervationCache):
    """The innervation eye ``e`` receives at head-referenced gazes (deg, arrays (n,)).

    Returns ``(start, activations, targets, residual_nm)``: rotations (n, 3, 3) to start each
    equilibrium from (where the command holds the healthy twin), the activations (n, 6), the
    targets (n, 3, 3: the twin's Listing rotations of the gazes themselves) and the largest
    torque (N·m) the twin's QP left at a commanded gaze. The command is the twin's for the
    gaze; with a comitant pathology (``offset_deg``, ``vertical_offset_deg``) the twin's for
    gaze + offset (``offset_kind`` "gaze") or the twin's for the gaze plus the primary-gaze
    innervation difference a(offset) - a(0), clipped to [0, 1] (``offset_kind`` "constant").
    """
    h = np.asarray(horizontal_deg, dtype=float)
    v = np.asarray(vertical_deg, dtype=float)
    inn = cache.get(e.healthy, e.head_sign * h, v)
    residual = float(np.max(np.abs(inn.residual_torque_nm)))
    if e.offset_deg and e.offset_kind == "constant":
        ref = cache.get(e.healthy, [0.0, e.offset_deg], [0.0, 0.0])
        acts = np.clip(inn.activations + (ref.activations[1] - ref.activations[0]), 0.0, 1.0)
        return inn.targets, acts, inn.targets, residual
    if e.offset_deg or e.vertical_offset_deg:
        cmd = cache.get(e.healthy, e.head_sign * h + e.offset_deg, v + e.vertical_offset_deg)
        residual = max(residual, float(np.max(np.abs(cmd.residual_torque_nm))))
        return cmd.targets, cmd.activations, inn.targets, residual
    return inn.targets, inn.activations, inn.targets, residual


def version_angles(positions, eyes, cache: InnervationCache) -> VersionAngles:
    """Deviation of each eye (and the relative deviation) in each head-referenced position."""
    positions = tuple(positions)
    if not positions:
        raise InputError("no gaze positions given")
    if not eyes:
        raise InputError("no eye given")
    h = np.array([p.horizontal_deg for p in positions])
    v = np.array([p.vertical_deg for p in positions])
    per_eye, fick = {}, {}
    residual = 0.0
    relative = np.zeros((len(positions), 3))
    for e in eyes:
        eye, targets, res = eye_in_version(e, h, v, cache)
        residual = max(residual, res)
        s = float(e.healthy.side)
        target = np.stack([np.array([s, 1.0, s]) * np.asarray(_fick(device_array(R)))
                           for R in targets])
        d = eye - target
        per_eye[e.role] = d
        fick[e.role] = eye
        relative[:, 0] += d[:, 0]
        relative[:, 2] += d[:, 2]
        relative[:, 1] += d[:, 1] if e.role == "patient" else -d[:, 1]
    if not np.all(np.isfinite(relative)):
        raise InputError("a gaze deviation is not finite")
    return VersionAngles(positions, relative, per_eye, fick, residual)


# ----------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class GazeDeviation:
    """The deviation in one gaze: + horizontal = exo, + vertical = the charted (patient) eye
    hyper, + torsion = excyclo. Angles in degrees, PD = 100 tan(angle)."""

    position: str
    gaze_horizontal_deg: float  # head-referenced target, + = patient's right
    gaze_vertical_deg: float
    horizontal_pd: float
    vertical_pd: float
    torsion_deg: float
    horizontal_deg: float
    vertical_deg: float


def gaze_table(angles: VersionAngles) -> tuple[GazeDeviation, ...]:
    rows = []
    for p, d in zip(angles.positions, angles.relative_rad):
        rows.append(GazeDeviation(
            position=p.name,
            gaze_horizontal_deg=float(p.horizontal_deg),
            gaze_vertical_deg=float(p.vertical_deg),
            horizontal_pd=float(pd_from_rad(d[0])),
            vertical_pd=float(pd_from_rad(d[1])),
            torsion_deg=math.degrees(d[2]),
            horizontal_deg=math.degrees(d[0]),
            vertical_deg=math.degrees(d[1]),
        ))
    return tuple(rows)


def lateral_positions(lateral_deg: float = DEFAULT_LATERAL_DEG) -> tuple[GazePosition, ...]:
    """Primary, right and left gaze: what lateral incomitance needs."""
    return nine_gaze_positions(lateral_deg)[:3]
