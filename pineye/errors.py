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
  equilibrium gaze). It carries ``reason``, ``value`` and ``bound`` as attributes; the
  command line exits with status 3.
- :class:`SolverError`: a numerical failure (a QP or Newton solve that did not converge where
  it should). It is a bug, or an edge the tests should own; the command line lets it show
  its traceback.
"""

from __future__ import annotations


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

    Attributes: ``reason`` (a short machine-readable tag, e.g. ``"force_ratio_bound"``,
    ``"recession_range"``, ``"no_stable_equilibrium"``), ``value`` (what was asked, e.g. the
    deviation in PD, or None) and ``bound`` (the limit that was reached, e.g. the largest
    deviation the muscle explains, or None).
    """

    def __init__(self, message: str, *, reason: str, value=None, bound=None):
        super().__init__(message)
        self.reason = reason
        self.value = value
        self.bound = bound


class SolverError(PineyeError, RuntimeError):
    """A numerical solver failed where it should not (a bug or an untested edge)."""


__all__ = ["PineyeError", "InputError", "PatientFileError", "OutputExistsError", "NoSolutionError",
           "SolverError"]
