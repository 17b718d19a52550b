"""The sensitivity study's runs through the compiled plan program under vmap: the same
recessions, force ratios and statuses as the per-run host pipeline (planned_recession, one
call per run), for exo and eso; a lane the program does not answer falls back to that
pipeline; studies of other sizes reuse the one compilation (fixed-size calls)."""

import logging

import jax
import numpy as np
import pytest

from pineye.errors import PineyeError, Status
from pineye.solvers.activation import DEFAULT_TONE
from pineye.studies import sensitivity
from pineye.studies.pipeline import planned_recession, with_patient
from pineye.surgery import arguments, planning, stepwise

TONE = DEFAULT_TONE
PARAMETERS = {p.name: p for p in sensitivity.load_parameters()}


def _study(kind, pds, names, eye="emmetropic"):
    return sensitivity.run_sensitivity_study(None, pds=pds, eyes=[eye], kind=kind,
                                             progress=False, tone=TONE,
                                             parameters=[PARAMETERS[n] for n in names],
                                             tornado_eye=eye, tornado_pd=pds[0])


def _per_run(result, kind):
    """(r* mm, force ratio, status) of each run by the per-run pipeline: the eager
    perturbation, the checks, the healthy QP and planned_recession, one run at a time."""
    out, designs = [], {}
    for r in result.runs:
        key = (r.eye, r.parameter, r.sign)
        if key not in designs:
            pm = arguments.resolve_patient(sensitivity.resolve_eye(r.eye).path)
            patient = (pm.patient if r.parameter == "nominal"
                       else sensitivity.perturbed(pm.patient, PARAMETERS[r.parameter], r.sign,
                                                  kind))
            sensitivity.check_patient(patient)
            pm = with_patient(pm, patient)
            designs[key] = pm, stepwise.healthy_activations(pm, tone=TONE).activations
        pm, act = designs[key]
        try:
            res = planned_recession(pm, act, kind, r.pd, tone=TONE)
            out.append((res.recession_mm, res.force_ratio, "ok"))
        except PineyeError as exc:
            out.append((None, None, f"no_plan: {exc}"))
    return out


def _assert_same(result, reference):
    for run, (r_mm, ratio, status) in zip(result.runs, reference, strict=True):
        assert run.status == status, run
        for got, want in ((run.recession_mm, r_mm), (run.force_ratio, ratio)):
            assert abs(got - want) <= 1e-6 and abs(got - want) <= 1e-6 * abs(want), (run, want)


@pytest.fixture(scope="module")
def exo_study():
    return _study("exo", (20.0, 30.0), ("lr_insertion_ap", "antagonist_f_max"))


def test_batched_study_gives_the_per_run_pipeline_numbers(exo_study):
    assert exo_study.n_runs == 10 and exo_study.n_failed == 0
    _assert_same(exo_study, _per_run(exo_study, "exo"))
    # the deltas and the tornado read the runs as before
    nominal = {r.pd: r.recession_mm for r in exo_study.runs if r.parameter == "nominal"}
    for r in exo_study.runs:
        assert r.delta_mm == pytest.approx(r.recession_mm - nominal[r.pd], abs=1e-12)
    assert exo_study.runs[0].recession_mm == pytest.approx(
        planning.plan(20.0, patient=sensitivity.resolve_eye("emmetropic").path,
                      tone=TONE).recession_mm, abs=1e-7)


def test_another_size_and_kind_reuse_the_compiled_program(exo_study, caplog):
    """An eso study of 3 runs after the exo study of 10: the calls have one shape, so the
    program is not compiled again (JAX's compile log and the jit cache say so)."""
    before = sensitivity.batched_plan_recession._cache_size()
    caplog.set_level(logging.WARNING)
    with jax.log_compiles():
        eso = _study("eso", (25.0,), ("tendon_slack",))
    compiled = [r.getMessage() for r in caplog.records
                if "batched_plan_recession" in r.getMessage()]
    assert compiled == [] and sensitivity.batched_plan_recession._cache_size() == before
    assert eso.n_runs == 3 and eso.n_failed == 0
    assert all(r.recession_mm > 0 for r in eso.runs)  # an MR recession for esotropia
    _assert_same(eso, _per_run(eso, "eso"))


def test_lanes_the_program_does_not_answer_go_to_the_host_pipeline(exo_study, monkeypatch):
    """A lane whose healthy QP fails its KKT test in JAX and a lane whose recession fit
    stopped are run again by the host pipeline, with its numbers and status."""
    real = sensitivity.batched_plan_recession
    lanes = []

    def failing(*args, **kw):
        out = jax.device_get(real(*args, **kw))
        ok = np.array(out.healthy_qp_ok)
        ok[0] = False
        status = np.array(out.recession.status)
        status[3] = Status.MAX_ITERATIONS
        lanes.append(1)
        return out._replace(healthy_qp_ok=ok,
                            recession=out.recession._replace(status=status))

    monkeypatch.setattr(sensitivity, "batched_plan_recession", failing)
    result = _study("exo", (20.0, 30.0), ("lr_insertion_ap", "antagonist_f_max"))
    assert lanes == [1]
    for got, want in zip(result.runs, exo_study.runs, strict=True):
        assert got.status == want.status == "ok"
        assert got.recession_mm == pytest.approx(want.recession_mm, abs=1e-6)
