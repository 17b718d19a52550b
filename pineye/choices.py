"""The model's named choices and the defaults the command line shows: plain values, no JAX.

Each tuple is the one list of a choice, re-exported by the module that implements it
(:mod:`pineye.model.forcelaw`, :mod:`pineye.model.objective`, :mod:`pineye.model.patient`,
:mod:`pineye.model.paths`, :mod:`pineye.surgery.pathology`, :mod:`pineye.surgery.procedures`,
:mod:`pineye.surgery.uncertainty`); it lives here so that ``pineye plan --help`` lists the
choices without importing the model (JAX, Pinocchio) behind them.
"""

FORCE_LAWS = ("lti", "hill")  # the muscle force laws (pineye.model.forcelaw)
DEFAULT_FORCE_LAW = "lti"
OBJECTIVES = ("activation", "recruitment")  # the activation QP's objectives
PULLEYS = ("active", "fixed")  # pulleys that follow the gaze (Kono, Clark & Demer 2002) or held at primary
PATHS = ("straight", "wrapped")  # muscle paths (pineye.model.paths)
DEFAULT_PATHS = "straight"
PATHOLOGIES = ("comitant", "overacting", "paretic")  # what explains a deviation
DEFAULT_PATHOLOGY = "comitant"
PROCEDURES = ("unilateral", "bilateral", "recess-resect")
DEFAULT_ALPHA = 1e-3  # the activation QP's regularisation weight, (N·mm)^2 (pineye.solvers.activation)
ALPHA_RANGE = (0.0, 1e6)  # the values of that weight a caller may give
DEFAULT_DRAWS = 1000  # drawn eyes of a plan's uncertainty
DEFAULT_SEED = 0
DEFAULT_WINDOW_MM = 2.5  # the dose window of the decision table (mm either side)

__all__ = ["FORCE_LAWS", "DEFAULT_FORCE_LAW", "DEFAULT_PATHS", "OBJECTIVES", "PULLEYS", "PATHS", "PATHOLOGIES", "DEFAULT_PATHOLOGY",
           "PROCEDURES", "DEFAULT_ALPHA", "ALPHA_RANGE", "DEFAULT_DRAWS", "DEFAULT_SEED", "DEFAULT_WINDOW_MM"]
