"""The architecture, checked: data flow one way (patient file -> model -> solvers -> surgery ->
clinical -> studies -> cli -> web), no two sibling layers of one rank import each other, no
import cycle of any length, no private name is imported across modules, every module has a
layer, every ``pytest.raises`` names its message, and the perturbation rules are one
implementation (exo and eso).

The rules live in ``layout_rules.py``; the tests below run them on the package and on mutated
copies of it (each mutation one way a rule could be broken), so a blind spot in the checker
fails here too."""

import ast
import shutil
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import layout_rules  # noqa: E402

PACKAGE = Path(__file__).resolve().parent.parent / "pineye"
TESTS = Path(__file__).resolve().parent


def test_the_package_keeps_every_layout_rule():
    found = layout_rules.problems(PACKAGE)
    assert not found, "\n".join(found)


# (file to edit, line appended, a phrase the checker must report)
MUTATIONS = {
    "plain import of a higher layer": (
        "model/globe.py", "import pineye.surgery.planning",
        "pineye.model.globe imports pineye.surgery.planning (a layer above)"),
    "the public face imported from inside": (
        "surgery/recession.py", "from pineye import plan",
        "pineye.surgery.recession imports pineye (a layer above)"),
    "relative import of a package above": (
        "model/muscle.py", "from .. import surgery",
        "pineye.model.muscle imports pineye.surgery (a layer above)"),
    "an import inside a function": (
        "solvers/equilibrium.py", "def _later():\n    from ..clinical import hess\n",
        "pineye.solvers.equilibrium imports pineye.clinical.hess (a layer above)"),
    "import_module with a string": (
        "clinical/hess.py",
        "import importlib\nimportlib.import_module('pineye.studies.myopia')",
        "pineye.clinical.hess imports pineye.studies.myopia (a layer above)"),
    "import_module with an f-string": (
        "surgery/cases.py",
        "from importlib import import_module\nname = 'x'\nimport_module(f'pineye.cli.{name}')",
        "pineye.surgery.cases imports pineye.cli (a layer above)"),
    "a module in no layer": (
        "newthing.py", "X = 1", "pineye.newthing is in no ranked layer"),
    "a sibling layer of the same rank": (
        "interop/conventions.py", "from ..solvers import equilibrium",
        "pineye.interop.conventions imports pineye.solvers.equilibrium (a sibling layer"),
    "two modules import each other": (
        "model/globe.py", "from . import insertions",
        "import cycle: pineye.model.globe -> pineye.model.insertions -> pineye.model.globe"),
    "a private name imported": (
        "model/muscle.py", "from .globe import _GL_X",
        "pineye.model.muscle imports the private pineye.model.globe._GL_X"),
    "a module ranked above in its layer": (
        "surgery/results.py", "from . import arguments",
        "pineye.surgery.results imports pineye.surgery.arguments (a module ranked above it"),
    "a private name reached through a module": (
        "model/muscle.py", "from . import globe\nY = globe._GL_W",
        "pineye.model.muscle reaches the private globe._GL_W"),
}


def _mutated_copy(tmp_path: Path, file: str, line: str) -> Path:
    root = tmp_path / "pineye"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__", "data"))
    target = root / file
    target.write_text((target.read_text() if target.exists() else "") + "\n" + line + "\n")
    return root


@pytest.mark.parametrize("name", sorted(MUTATIONS))
def test_the_layout_checker_catches_a_mutated_copy(name, tmp_path):
    file, line, expected = MUTATIONS[name]
    found = layout_rules.problems(_mutated_copy(tmp_path, file, line))
    assert any(expected in p for p in found), (expected, found)


def test_the_layout_checker_catches_a_cycle_of_three(tmp_path):
    root = _mutated_copy(tmp_path, "model/a3.py", "from . import b3")
    (root / "model" / "b3.py").write_text("from . import c3\n")
    (root / "model" / "c3.py").write_text("from . import a3\n")
    found = [p for p in layout_rules.problems(root) if p.startswith("import cycle")]
    assert found == ["import cycle: pineye.model.a3 -> pineye.model.b3 -> pineye.model.c3 "
                     "-> pineye.model.a3"], found


def test_the_layout_checker_names_a_ranked_module_that_is_gone(tmp_path):
    root = _mutated_copy(tmp_path, "surgery/stepwise.py", "")
    (root / "surgery" / "stepwise.py").unlink()
    found = layout_rules.problems(root)
    assert "MODULE_RANK names pineye.surgery.stepwise, which is not a module of the package" \
        in found, found


def _raises_without_match(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and node.func.attr == "raises" and getattr(node.func.value, "id", "") == "pytest"
                and not any(k.arg == "match" for k in node.keywords)):
            out.append(f"{path.name}:{node.lineno}")
    return out


def test_every_pytest_raises_names_the_message_it_expects():
    missing = [where for p in sorted(TESTS.glob("test_*.py")) for where in _raises_without_match(p)]
    assert not missing, "pytest.raises without match=: " + ", ".join(missing)


def test_the_raises_check_catches_a_bare_raises(tmp_path):
    bad = tmp_path / "test_x.py"
    bad.write_text("import pytest\ndef test_x():\n    with pytest.raises(ValueError):\n        int('a')\n")
    assert _raises_without_match(bad) == ["test_x.py:3"]


@pytest.mark.parametrize("kind,operated,antagonist", [("exo", "LR", "MR"), ("eso", "MR", "LR")])
def test_one_set_of_perturbation_rules_for_the_study_and_the_cohort(kind, operated, antagonist):
    """The sensitivity study's one-at-a-time perturbation equals the cohort's vector rule
    with one non-zero entry, and acts on the operated muscle of the kind (MR for esotropia)."""
    from pineye.model.patient import MUSCLES, load_patient
    from pineye.model.perturbations import (PARAMETER_NAMES, load_parameters, perturbed,
                                            perturbed_patient)

    base = load_patient().patient
    eye = jnp.eye(6)
    i, j = MUSCLES.index(operated), MUSCLES.index(antagonist)
    for k, p in enumerate(load_parameters()):
        one = perturbed(base, p, +1, kind)
        delta = p.sd * 1e-3 if p.sd_unit == "mm" else p.sd
        vec = perturbed_patient(base, jnp.zeros(6).at[PARAMETER_NAMES.index(p.name)].set(delta),
                                eye[i], eye[j])
        for a, b in zip(np.asarray(one.insertion), np.asarray(vec.insertion)):
            np.testing.assert_allclose(a, b, atol=1e-15)
        np.testing.assert_allclose(np.asarray(one.f_max), np.asarray(vec.f_max))
        np.testing.assert_allclose(np.asarray(one.pulley), np.asarray(vec.pulley))
        changed = {m for m, a, b in zip(MUSCLES, np.asarray(one.insertion),
                                        np.asarray(base.insertion)) if not np.allclose(a, b)}
        if p.name == "lr_insertion_ap":
            assert changed == {operated}
        if p.name == "lr_pulley_vertical":
            moved = np.flatnonzero(~np.isclose(np.asarray(one.pulley)[:, 1],
                                               np.asarray(base.pulley)[:, 1]))
            assert list(moved) == [i]
        if p.name == "antagonist_f_max":
            ratio = np.asarray(one.f_max) / np.asarray(base.f_max)
            assert ratio[j] == pytest.approx(1 + p.sd) and np.allclose(np.delete(ratio, j), 1)
