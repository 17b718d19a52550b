"""The architecture, checked: data flow one way (patient file -> model -> solvers -> surgery ->
clinical/studies -> cli -> web), no two modules import each other, no private name is
imported across modules, and the perturbation rules are one implementation (exo and eso)."""

import ast
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "pineye"
# A module may import from its own layer or below (rank <=); interop sits on the model.
RANK = {"errors": 0, "units": 0, "version": 0, "datafiles": 0, "checks": 1, "model": 2,
        "interop": 3, "solvers": 3, "surgery": 4, "options": 4, "clinical": 5, "studies": 5, "cli": 7,
        "web": 8}


def _imports():
    """{module: {(imported module, name)}} for every ``from pineye... import`` in the package."""
    out = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
        me = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("pineye"):
                out.setdefault(me, set()).update((target, a.name) for a in node.names)
    return out


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_import_runs_back_up_and_no_private_names_cross():
    problems = []
    imports = _imports()
    for me, targets in imports.items():
        for target, name in targets:
            mine, theirs = RANK.get(_layer(me)), RANK.get(_layer(target))
            if mine is not None and theirs is not None and theirs > mine:
                problems.append(f"{me} imports {target} (a layer above)")
            if name.startswith("_") and not name.startswith("__") and target != me:
                problems.append(f"{me} imports the private {target}.{name}")
    assert not problems, "\n".join(sorted(problems))


def test_no_private_name_is_reached_through_another_module():
    """``other._name`` on a pineye module bound by an import is as private as importing it."""
    problems = []
    for path in PACKAGE.rglob("*.py"):
        tree = ast.parse(path.read_text())
        modules = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("pineye")):
                modules.update(a.asname or a.name for a in node.names)
            if isinstance(node, ast.Import):
                modules.update((a.asname or a.name).split(".")[0] for a in node.names
                               if a.name.startswith("pineye"))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in modules and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                problems.append(f"{path.relative_to(PACKAGE)}: {node.value.id}.{node.attr}")
    assert not problems, "\n".join(sorted(problems))


def test_no_two_modules_import_each_other():
    imports = {m: {t if t != "pineye" else t for t, _ in ts} for m, ts in _imports().items()}
    modules = {m: {f"{t}.{n}" if f"{t}.{n}" in imports else t for t, n in ts}
               for m, ts in _imports().items()}
    mutual = sorted({tuple(sorted((a, b))) for a, bs in modules.items() for b in bs
                     if b != a and a in modules.get(b, ())})
    assert not mutual, mutual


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
