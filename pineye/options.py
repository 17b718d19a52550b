"""The model options: one frozen, hashable record of every configuration choice of a plan.

:class:`ModelOptions` holds the choices the planners, the studies and the clinical outputs
repeat (the pulleys, the pathology, the force law, the activation objective, the muscle
paths, the planning tone or its calibration file, the QP regularisation alpha and the QP
solver), with ONE set of defaults. It is validated once, when it is built
(:meth:`ModelOptions.__post_init__`: a bad value raises :class:`~pineye.errors.InputError`
naming it), so the functions that take it need not check again; it is frozen and hashable,
so it can be a ``jax.jit`` static argument or a cache key. The command line and the web page
build it from their flags and fields (:meth:`ModelOptions.from_mapping`).

``force_law``, ``objective`` and ``paths`` default to None: the patient model's own (its
file's choice; the bundled eye's defaults are those of :mod:`pineye.model.forcelaw`,
:mod:`pineye.model.objective` and :mod:`pineye.model.paths`). ``tone`` None and
``calibration`` None: the tone of the shipped calibration (pineye/data/calibration.json).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

from .checks import check_qp_parameters, check_tone, choice, text
from .errors import InputError
from .choices import (DEFAULT_ALPHA, DEFAULT_PATHOLOGY, FORCE_LAWS, OBJECTIVES,
                      PATHOLOGIES, PATHS, PULLEYS)


@dataclass(frozen=True)
class ModelOptions:
    """The configuration of a plan (module docstring). Every field has the one default."""

    #: "active" (pulleys follow the gaze) or "fixed" (held at their primary place)
    pulleys: str = "active"
    #: "comitant" (innervational), "overacting" or "paretic" (:mod:`pineye.surgery.pathology`)
    pathology: str = DEFAULT_PATHOLOGY
    #: "lti" or "hill", or None: the patient model's own (:mod:`pineye.model.forcelaw`)
    force_law: str | None = None
    #: "activation" or "recruitment", or None: the patient model's own
    objective: str | None = None
    #: "straight" or "wrapped", or None: the patient model's own (:mod:`pineye.model.paths`)
    paths: str | None = None
    #: the planning tone (activation in [0, 1]), or None: the calibration's
    tone: float | None = None
    #: a calibration file written by ``pineye calibrate`` (a path string), or None: shipped
    calibration: str | None = None
    #: the activation QP's regularisation weight (dimensionless, >= 0)
    alpha: float = DEFAULT_ALPHA
    #: the QP solver: "proxsuite" (the compiled JAX QP, checked and backed by proxsuite) or
    #: another :mod:`qpsolvers` back-end name (the host pipeline)
    solver: str = "proxsuite"

    def __post_init__(self):
        choice(self.pulleys, "pulleys", PULLEYS)
        choice(self.pathology, "pathology", PATHOLOGIES)
        for name, allowed in (("force_law", FORCE_LAWS), ("objective", OBJECTIVES),
                              ("paths", PATHS)):
            value = getattr(self, name)
            if value is not None:
                choice(value, name.replace("_", " "), allowed)
        if self.tone is not None and self.calibration is not None:
            raise InputError("give the planning tone once: tone or a calibration file, not both")
        alpha, _ = check_qp_parameters(self.alpha, 0.0 if self.tone is None else self.tone)
        object.__setattr__(self, "alpha", alpha)
        if self.tone is not None:
            object.__setattr__(self, "tone", check_tone(self.tone))
        if self.calibration is not None:
            if not isinstance(self.calibration, (str, os.PathLike)):
                raise InputError(f"a calibration file must be a path, got {self.calibration!r}")
            object.__setattr__(self, "calibration", os.fspath(self.calibration))
        text(self.solver, "solver", 40)

    def replace(self, **changes) -> "ModelOptions":
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def planning_keywords(self) -> dict:
        """The options as the keywords of :func:`pineye.surgery.planning.plan`."""
        return dataclasses.asdict(self)

    @classmethod
    def from_mapping(cls, values, **overrides) -> "ModelOptions":
        """Options from a mapping of flags or form fields (keys are field names; absent or
        None keys keep the default; unknown keys are ignored), then ``overrides``."""
        get = values.get if hasattr(values, "get") else (lambda k, d=None: getattr(values, k, d))
        fields = {}
        for f in dataclasses.fields(cls):
            v = get(f.name, None)
            if v is not None:
                fields[f.name] = os.fspath(v) if isinstance(v, os.PathLike) else v
        fields.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**fields)


#: The defaults, as one object.
DEFAULT_OPTIONS = ModelOptions()
FIELDS = tuple(f.name for f in dataclasses.fields(ModelOptions))
#: The fields whose default is None (None given for one keeps the option's value).
OPTIONAL = frozenset(f.name for f in dataclasses.fields(ModelOptions) if f.default is None)


def model_options(options: ModelOptions | None = None, **keywords) -> ModelOptions:
    """The options of a call: ``options`` (default :data:`DEFAULT_OPTIONS`) with the
    keywords given (the functions' older per-option keywords), validated by
    :class:`ModelOptions`. None keeps the option's value for the fields whose default is
    None (``force_law``, ``objective``, ``paths``, ``tone``, ``calibration``: "the model's
    own" / "the shipped calibration"); for the others (``pulleys``, ``pathology``,
    ``alpha``, ``solver``) None is not a value, and is refused by the field's check. An
    unknown keyword is an InputError naming the valid ones."""
    if options is not None and not isinstance(options, ModelOptions):
        raise InputError(f"options must be a ModelOptions, got {type(options).__name__}")
    unknown = sorted(set(keywords) - set(FIELDS))
    if unknown:
        raise InputError(f"unknown option(s) {', '.join(unknown)}; the options are "
                         f"{', '.join(FIELDS)}")
    base = DEFAULT_OPTIONS if options is None else options
    changes = {k: v for k, v in keywords.items() if v is not None or k not in OPTIONAL}
    return base.replace(**changes) if changes else base


def split_options(options: ModelOptions | None, keywords: dict) -> tuple[ModelOptions, dict]:
    """(the :class:`ModelOptions` of a call, its other keywords): the keywords named as
    option fields are taken out of ``keywords`` and applied to ``options``
    (:func:`model_options`); the rest (a function's own keywords) are returned as given."""
    own = {k: v for k, v in keywords.items() if k in FIELDS}
    rest = {k: v for k, v in keywords.items() if k not in FIELDS}
    return model_options(options, **own), rest


__all__ = ["ModelOptions", "DEFAULT_OPTIONS", "model_options", "split_options"]
