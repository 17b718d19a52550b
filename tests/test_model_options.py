"""One options object at every public function that takes model choices: ``options=`` (a
ModelOptions) and the older per-option keywords, both through ModelOptions' one validation."""

from __future__ import annotations

import inspect

import pytest

import pineye
from pineye.errors import InputError
from pineye.options import FIELDS, ModelOptions, split_options
from pineye.surgery.uncertainty import dose_uncertainty

TAKES_OPTIONS = ("plan", "simulate", "plan_procedure", "fit_measurements", "plan_measured",
                 "nine_gaze", "hess_chart")


@pytest.mark.parametrize("name", TAKES_OPTIONS)
def test_public_functions_take_options_not_their_own_option_keywords(name):
    params = inspect.signature(getattr(pineye, name)).parameters
    assert "options" in params
    restated = [f for f in FIELDS if f in params]
    assert not restated, f"{name} restates the options {restated} as its own keywords"


def test_dose_uncertainty_takes_options():
    params = inspect.signature(dose_uncertainty).parameters
    assert "options" in params and not [f for f in FIELDS if f in params]
    with pytest.raises(InputError, match="solver 'quadprog' is not available here"):
        dose_uncertainty(25.0, "exo", solver="quadprog")


@pytest.mark.parametrize("call", [
    lambda: pineye.nine_gaze(25.0, "exo", pulleys="bogus"),
    lambda: pineye.hess_chart(25.0, "exo", options=ModelOptions(), pathology="overactive"),
    lambda: pineye.plan_procedure(25.0, "exo", "bilateral", force_law="spring"),
    lambda: pineye.fit_measurements([{"position": "primary", "horizontal_pd": 20}], "exo",
                                    pathology=None),
])
def test_a_bad_option_is_refused_by_the_one_validation(call):
    with pytest.raises(InputError, match=r"(pulleys|pathology|force law) must be one of"):
        call()


def test_none_keeps_only_the_options_whose_default_is_none():
    opts, rest = split_options(ModelOptions(force_law="hill"),
                               {"force_law": None, "share": 0.5, "tone": None})
    assert opts == ModelOptions(force_law="hill") and rest == {"share": 0.5}
    with pytest.raises(InputError, match="pulleys must be one of"):
        split_options(None, {"pulleys": None})


def test_options_and_keywords_plan_the_same():
    by_keywords = pineye.plan_procedure(25.0, "exo", "unilateral", pathology="overacting")
    by_options = pineye.plan_procedure(25.0, "exo", "unilateral",
                                       options=ModelOptions(pathology="overacting"))
    assert by_options.pathology == by_keywords.pathology == "overacting"
    assert by_options.doses[0].exact_mm == by_keywords.doses[0].exact_mm
    direct = pineye.plan(25.0, "exo", pathology="overacting")
    assert by_options.doses[0].exact_mm == pytest.approx(direct.recession_mm, abs=1e-12)
