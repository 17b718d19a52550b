r"""The one solver protocol: every iterative solve returns a :class:`SolverResult`.

A :class:`SolverResult` is a pytree (a NamedTuple of arrays, so it passes through ``jit``
and ``vmap``; under ``vmap`` every field gains the batch axis) with four common fields:

- ``value``: what was solved for, in SI units (the equilibrium rotation (3, 3); the force
  ratio k, dimensionless; the comitant offset, rad; the recession r*, m of sclera; ...);
- ``status``: a :class:`Status` code (int32 array; ``Status(int(status))`` on the host);
- ``iterations``: the outer iterations the solve took;
- ``residual``: the size of what the solve drove to zero at ``value``, in the units the
  solver's docstring names (N·m of net torque for the equilibrium, rad of deviation for
  the pathology and recession fits);

and ``aux``, the solver's own extra outputs as a NamedTuple (the Jacobian of the
equilibrium, the rotation reached by a fit, ...). Attributes of ``aux``, and the solver's
own name for ``value`` and ``residual`` (``aux.value_name``, ``aux.residual_name``, e.g.
``eq.rotation`` for ``eq.value``), read through the result: ``fit.force_ratio``,
``eq.jacobian``.

:data:`TOLERANCES` is the one tolerance configuration every solve reads
(:class:`Tolerances`: the stopping tolerance of each solve in its own unit, and the one
iteration limit of the compiled Newton-type loops). :class:`~pineye.errors.NoSolutionError`
carries the :class:`Status` of the solve that had no answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp

from ..errors import Status


@dataclass(frozen=True)
class Tolerances:
    """The tolerances of every solve, each in the unit of what it drives to zero.

    ``torque_nm``: the equilibrium's |tau_net| (N·m; ~1e-11 rad of gaze at the plant's
    ~1e-2 N·m/rad stiffness); ``force_ratio_rad``: the pathology fit's |D(k) - D_meas|;
    ``comitant_rad``: the comitant offset's |D(delta) - D_meas|; ``recession_step_m``: the
    recession fit's Gauss-Newton step (m of sclera); ``recession_rad``: its |D(r*)|;
    ``max_iterations``: the one iteration limit of the compiled Newton-type loops (the
    equilibrium, the force ratio, the comitant offset, the recession's two stages; each
    converges in fewer than 20 where a solution exists); ``max_fit_iterations``: the
    Levenberg-Marquardt steps of the measured-field fit (host loop, each step a Jacobian of
    the whole field). Angles in rad.
    """

    torque_nm: float = 1e-13
    force_ratio_rad: float = 1e-10
    comitant_rad: float = 1e-10
    recession_step_m: float = 1e-12
    recession_rad: float = 1e-11
    max_iterations: int = 60
    max_fit_iterations: int = 30


#: The one tolerance configuration of pineye's solvers.
TOLERANCES = Tolerances()


class SolverResult(NamedTuple):
    """The result of an iterative solve (module docstring): value, status, iterations,
    residual, and the solver's own extras in ``aux``."""

    value: Any
    status: Any  # int32 Status code
    iterations: Any
    residual: Any
    aux: Any = None

    def __getattr__(self, name):  # only called when normal lookup fails
        if name.startswith("__"):
            raise AttributeError(name)
        aux = tuple.__getitem__(self, 4)
        if aux is not None:
            if name == getattr(aux, "value_name", None):
                return tuple.__getitem__(self, 0)
            if name == getattr(aux, "residual_name", None):
                return tuple.__getitem__(self, 3)
            try:
                return getattr(aux, name)
            except AttributeError:
                pass
        raise AttributeError(f"{type(aux).__name__} result has no field {name!r}")

    @property
    def converged(self):
        """True (array) where the solve met its tolerance with a valid answer: status
        CONVERGED (for an equilibrium: also UNSTABLE, which met its tolerance; use
        ``ok`` or ``stable`` for the stable answer)."""
        return (self.status == Status.CONVERGED) | (self.status == Status.UNSTABLE)

    @property
    def ok(self):
        """True (array) where status is CONVERGED."""
        return self.status == Status.CONVERGED

    def status_of(self) -> Status:
        """The host-side :class:`Status` of an unbatched result."""
        return Status(int(self.status))


def first_status(*cases):
    """The status code of the first ``(condition, Status)`` pair whose condition holds,
    CONVERGED where none does: pure JAX (array conditions), for building ``status`` inside
    a compiled solve."""
    status = jnp.asarray(int(Status.CONVERGED), dtype=jnp.int32)
    for condition, code in reversed(cases):
        status = jnp.where(condition, jnp.int32(int(code)), status)
    return status


__all__ = ["Status", "SolverResult", "Tolerances", "TOLERANCES", "first_status"]
