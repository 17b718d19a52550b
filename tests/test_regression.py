"""The model's numbers do not move: the six default plans and the nine-gaze rows of 25 PD
exotropia, computed through the command line's JSON, against the stored baseline
(benchmarks/regression_baseline.json) to 1e-6 mm, 1e-4 PD (and deg), 1e-6 for activations
and other dimensionless numbers; strings equal. benchmarks/regression.py prints the whole
table (also the validation and the myopia study) and, with --write-baseline, regenerates the
baseline after a deliberate model change."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "regression.py"
_spec = importlib.util.spec_from_file_location("pineye_regression", _PATH)
regression = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regression)

BASELINE = regression.load_baseline()


@pytest.mark.slow  # six plans (two of them two-muscle) and a nine-gaze table, each compiled
@pytest.mark.parametrize("section", regression.CHEAP)
def test_numbers_match_the_baseline(section):
    current, _ = regression.compute([section])
    rows = regression.compare(BASELINE[section], current[section])
    assert len(rows) > 100  # the JSON was read, not an empty tree
    bad = [r for r in rows if not r["ok"]]
    assert not bad, "\n".join(f"{r['path']}: {r['baseline']!r} -> {r['current']!r}"
                              for r in bad[:20])


def test_the_comparison_can_fail():
    base = {"a": {"recession_mm": 5.0, "horizontal_pd": 1.0, "LR": 0.2, "muscle": "LR",
                  "wall_time_s": 1.0}}
    same = {"a": {"recession_mm": 5.0 + 5e-7, "horizontal_pd": 1.0 + 5e-5, "LR": 0.2 + 5e-7,
                  "muscle": "LR", "wall_time_s": 9.0}}
    assert all(r["ok"] for r in regression.compare(base, same))
    for key, value in (("recession_mm", 5.0 + 2e-6), ("horizontal_pd", 1.0 + 2e-4),
                       ("LR", 0.2 + 2e-6), ("muscle", "MR")):
        moved = {"a": {**same["a"], key: value}}
        bad = [r["path"] for r in regression.compare(base, moved) if not r["ok"]]
        assert bad == [f"a.{key}"]
    assert not all(r["ok"] for r in regression.compare(base, {"a": {}}))  # a number missing
