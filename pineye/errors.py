"""The errors pineye raises, by kind (after pink's ``exceptions.py``).

Every error the library raises on purpose is a :class:`PineyeError`; catch that to catch them
all. The kinds tell a caller what to do without matching message text:

- :class:`InputError`: a value from the user is not one pineye accepts. The message names
  the value and the valid range; the command line exits with status 2.
- :class:`PatientFileError`: a patient file that cannot describe a physical eye (an
  :class:`InputError`).
- :class:`OutputExistsError`: an output file that exists (or is a symlink, a directory, a device
  or a FIFO) where pineye would write (an :class:`InputError`, and a ``FileExistsError``).
- :class:`NoSolutionError`: the input is valid but the model has no answer (no force of the
  muscle explains the deviation, no recession within the search range corrects it, no stable
  equilibrium gaze). It carries ``status`` (the
  :class:`Status` of the solve that had no answer), ``solver`` (which
  solve: "equilibrium", "force_ratio", "comitant", "recession", "measured_fit", ...),
  ``value`` and ``bound`` as attributes; the command line exits with status 3.
- :class:`SolverError`: a numerical failure (a QP or Newton solve that did not converge where
  it should). It is a bug, or an edge the tests should own; the command line lets it show
  its traceback.
"""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """How an iterative solve ended (the codes of ``SolverResult.status``)."""

    CONVERGED = 0  #: the tolerance was met (and, for an equilibrium, the gaze is stable)
    MAX_ITERATIONS = 1  #: the iteration limit was reached before the tolerance
    DIVERGED = 2  #: the iterate became non-finite
    UNSTABLE = 3  #: an equilibrium met its tolerance but is unstable (sym(J) not < 0)
    AT_BOUND = 4  #: the solution is pinned at a bound of the search range: none inside it
    INNER_FAILED = 5  #: an inner solve (an equilibrium, a QP) did not converge
    NOT_IDENTIFIABLE = 6  #: the data do not determine the parameters (a fit's sensitivity)
    INFEASIBLE = 7  #: no candidate satisfies the constraints (no valid draw, no better fit)
    STAGNATED = 8  #: the solve stopped making progress before it met its tolerance

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    Status.CONVERGED: "converged",
    Status.MAX_ITERATIONS: "did not converge within the iteration limit",
    Status.DIVERGED: "diverged (non-finite iterate)",
    Status.UNSTABLE: "found an unstable equilibrium",
    Status.AT_BOUND: "has no solution inside its search range",
    Status.INNER_FAILED: "lost its inner equilibrium or QP solve",
    Status.NOT_IDENTIFIABLE: "cannot identify its parameters from the data",
    Status.INFEASIBLE: "has no candidate satisfying its constraints",
    Status.STAGNATED: "stopped making progress before its tolerance",
}


class PineyeError(Exception):
    """Base class of every error pineye raises on purpose."""


class InputError(PineyeError, ValueError):
    """A bad value from the user; the message names it and the valid range."""


class PatientFileError(InputError):
    """A patient file that cannot describe a physical eye; the message names the problem."""


class OutputExistsError(InputError, FileExistsError):
    """An output path that already exists (and ``force`` was not given), or that is not a
    regular file pineye may replace (a symlink, a directory, a device, a FIFO); the message
    names it."""


class NoSolutionError(PineyeError):
    """The model has no answer for valid input.

    Attributes: ``status`` (a :class:`Status`: how the solve ended,
    e.g. ``Status.AT_BOUND`` when no force ratio or recession in the search range explains
    the deviation, ``Status.UNSTABLE`` for an unstable equilibrium gaze), ``solver`` (the
    solve that had no answer), ``value`` (what was asked, e.g. the deviation in PD, or None)
    and ``bound`` (the limit that was reached, e.g. the largest deviation the muscle
    explains, or None). ``status`` defaults to ``Status.INFEASIBLE``, ``solver`` to
    "model". ``reason`` is ``"<solver>_<status>"`` in lower case (e.g.
    ``"force_ratio_at_bound"``): one tag of the two.
    """

    def __init__(self, message: str, *, status=Status.INFEASIBLE, solver: str = "model",
                 value=None, bound=None):
        super().__init__(message)
        self.status = Status(status)
        self.solver = solver
        self.reason = f"{self.solver}_{self.status.name.lower()}"
        self.value = value
        self.bound = bound


class SolverError(PineyeError, RuntimeError):
    """A numerical solver failed where it should not (a bug or an untested edge)."""


__all__ = ["Status", "PineyeError", "InputError", "PatientFileError", "OutputExistsError",
           "NoSolutionError", "SolverError"]
