"""pineye: strabismus surgery planned from a differentiable static model of the eye.

The public API, in the order data flows (patient file -> model -> solvers -> surgery ->
clinical outputs)::

    import pineye
    p = pineye.plan(deviation_pd=25, kind="exo")       # a Plan; p.to_json()
    s = pineye.simulate(recession_mm=8.5, deviation_pd=25, kind="exo")
    mp = pineye.plan_measured("nine.csv", "exo")       # pathology fitted to a measured field
    ng = pineye.nine_gaze(25, "exo")                   # nine-gaze table, pre/post-operative
    pm = pineye.load_patient("my_eye.urdf")            # a PatientModel
    spec = pineye.generate_patient(-9.0)               # a myopic eye (PatientSpec)

Every result type (a frozen dataclass: ``Plan``, ``Simulation``, ``ProcedurePlan``,
``MeasurementFit``, ``NineGaze``, ``HessChart``, ``IncomitanceReport``, ``BatchPlan``, ...)
documents each field with its unit and serialises the same way: ``to_dict()`` (plain JSON
values, no NaN) and ``to_json()`` (:mod:`pineye.records`).

Errors are :mod:`pineye.errors` kinds (:class:`PineyeError` and its subclasses).

**Precision.** The numerical core is JAX in float64. ``import pineye`` alone imports no JAX
and changes nothing in the process: the names below are loaded on first use, and 64-bit mode
is switched on by :mod:`pineye.model`, the first pineye module that makes JAX arrays, before it
makes any (``jax.config.update("jax_enable_x64", True)``: it applies to the whole process, as
JAX's configuration does).
"""

from importlib import import_module

from .errors import InputError, NoSolutionError, PatientFileError, PineyeError, SolverError, Status

from .version import __version__

# public name -> module that defines it (loaded on first use: PEP 562)
_LAZY = {
    # patients
    "load_patient": "pineye.model.patient",
    "PatientModel": "pineye.model.patient",
    "PatientSpec": "pineye.model.patient",
    "MUSCLES": "pineye.model.patient",
    "generate_patient": "pineye.model.variants",
    "write_patient_file": "pineye.model.variants",
    # the model options (one frozen object: pulleys, pathology, force law, ...)
    "ModelOptions": "pineye.options",
    # planning
    "plan": "pineye.surgery.planning",
    "simulate": "pineye.surgery.planning",
    "Plan": "pineye.surgery.results",
    "Simulation": "pineye.surgery.results",
    "Deviation": "pineye.surgery.results",
    "StepInfo": "pineye.surgery.results",
    "PlanResult": "pineye.surgery.results",
    "plan_procedure": "pineye.surgery.procedures",
    "ProcedurePlan": "pineye.surgery.procedures",
    "MuscleDose": "pineye.surgery.results",
    "EyeShare": "pineye.surgery.procedures",
    "Operation": "pineye.surgery.operations",
    "BatchPlan": "pineye.surgery.batch",
    # measured fields of gaze: the pathology fitted to every position, and its plan
    "read_measurements": "pineye.surgery.measurements",
    "Measurements": "pineye.surgery.measurements",
    "Measurement": "pineye.surgery.measurements",
    "fit_measurements": "pineye.surgery.fit",
    "plan_measured": "pineye.surgery.fit",
    "MeasurementFit": "pineye.surgery.fit",
    "MeasuredPlan": "pineye.surgery.fit",
    "PositionResidual": "pineye.surgery.fit",
    # clinical outputs
    "nine_gaze": "pineye.clinical.ninegaze",
    "NineGaze": "pineye.clinical.ninegaze",
    "incomitance_report": "pineye.clinical.ninegaze",
    "IncomitanceReport": "pineye.surgery.incomitance",
    "Incomitance": "pineye.surgery.incomitance",
    "hess_chart": "pineye.clinical.hess",
    "HessChart": "pineye.clinical.hess",
    "HessPoint": "pineye.clinical.hess",
    "describe_patient": "pineye.clinical.describe",
    "PatientDescription": "pineye.clinical.describe",
    "MuscleAtPrimary": "pineye.clinical.describe",
    # other engines
    "export_osim": "pineye.interop.opensim",
    "import_osim": "pineye.interop.opensim",
}

__all__ = ["__version__", "PineyeError", "InputError", "PatientFileError", "NoSolutionError",
           "SolverError", "Status", *_LAZY]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'pineye' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
