"""The package's architecture as a checkable graph (used by ``test_layout.py``).

Every module of the package is a node; an edge ``a -> b`` is any way ``a`` can load ``b``:

- ``import pineye.x.y`` and ``import pineye.x.y as z`` (edge to ``pineye.x.y``);
- ``from pineye.x import y`` / ``from ..x import y`` / ``from .. import x``: an edge to
  ``pineye.x.y`` when that is a module, else to ``pineye.x``;
- a string constant that names a dotted module (``"pineye.x"``: the argument of
  ``import_module``, a table of lazy names), the package itself as the argument of
  ``import_module``/``__import__``, and an f-string whose constant head names a package
  (``f"pineye.studies.{name}"``: an edge to ``pineye.studies``, except from inside that
  package, where it loads a sibling) — so an import cannot hide in a string.

Imports inside functions count like the ones at the top. The rules checked:

1. every module belongs to a ranked layer (``RANK``): a new top-level module or package has
   to be placed;
2. no edge runs to a higher rank (data flows one way), and no edge joins two different layers
   of equal rank (siblings stay independent);
3. no private name (``_x``) is imported from, or reached as an attribute of, another module;
4. the module graph has no cycle (two modules importing each other, or a loop of three or
   more), package ``__init__`` files included;
5. inside a layer, the modules ranked in ``MODULE_RANK`` (a chain of one concept each, such
   as the plan's) import only modules of their own or a lower rank.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

# Layer -> rank. A module may import its own layer or lower ranks; two different layers of
# the same rank may not import each other. "pineye" is the package's own __init__ (the public
# face, which nothing inside may import), "__main__" the ``python -m pineye`` entry.
RANK = {
    "errors": 0, "version": 0, "data": 0, "choices": 0,
    "units": 1, "inputs": 1, "records": 1, "arrays": 1, "solving": 1, "parallel": 1,
    "checks": 2, "datafiles": 2, "exported": 2,
    "outputs": 3, "options": 3,
    "model": 4,
    "solvers": 5, "interop": 5,
    "surgery": 6,
    "clinical": 7,
    "studies": 8,
    "cli": 9,
    "web": 10,
    "pineye": 11,
    "__main__": 12,
}

# Module -> rank inside its layer, for chains of modules of one concept each: the plan's
# results -> the tone -> the checked arguments -> the host steps -> the pipeline.
MODULE_RANK = {
    "pineye.surgery.results": 0,
    "pineye.surgery.calibrations": 1,
    "pineye.surgery.arguments": 2,
    "pineye.surgery.stepwise": 3,
    "pineye.surgery.planning": 4,
}


@dataclass
class Graph:
    """The modules (dotted names), the edges between them, and the private names used."""

    modules: set[str] = field(default_factory=set)
    edges: dict[str, set[str]] = field(default_factory=dict)
    private: list[str] = field(default_factory=list)


def module_name(path: Path, root: Path) -> str:
    """``root/pineye/a/b.py`` -> ``pineye.a.b``; a package's ``__init__`` -> the package."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer(module: str) -> str:
    """The layer of a module: its first component below the package (``pineye`` itself for
    the package's ``__init__``)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _resolve(me: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = me.split(".") if is_package else me.split(".")[:-1]
    base = base[:len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _loads_by_name(call: ast.Call) -> bool:
    """``import_module(...)``, ``importlib.import_module(...)`` or ``__import__(...)``."""
    f = call.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
    return name in ("import_module", "__import__")


def build(root: Path) -> Graph:
    """The import graph of the package at ``root`` (a folder holding ``__init__.py``)."""
    top = root.name
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    g = Graph(modules=set(files))

    def target(name: str) -> str | None:
        while name and name not in g.modules:
            name = name.rpartition(".")[0]
        return name or None

    for me, path in files.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        is_package = path.name == "__init__.py"
        out: set[str] = set()
        bound: set[str] = set()  # local names bound to package modules
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name == top or a.name.startswith(top + "."):
                        t = target(a.name)
                        if t:
                            out.add(t)
                        bound.add(a.asname or a.name.split(".")[0])
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(me, is_package, node)
                if not (base == top or base.startswith(top + ".")):
                    continue
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    if sub in g.modules:
                        out.add(sub)
                        bound.add(a.asname or a.name)
                    else:
                        t = target(base)
                        if t:
                            out.add(t)
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            g.private.append(f"{me} imports the private {base}.{a.name}")
            elif isinstance(node, ast.Call) and _loads_by_name(node):
                arg = node.args[0] if node.args else None
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str) and target(arg.value):
                    out.add(target(arg.value))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                if "." in node.value and node.value in g.modules:
                    out.add(node.value)
            elif isinstance(node, ast.JoinedStr) and node.values:
                head = node.values[0]
                if isinstance(head, ast.Constant) and isinstance(head.value, str):
                    prefix = head.value.rstrip(".")
                    t = target(prefix) if prefix.startswith(top) else None
                    # f"pineye.cli.{name}" inside pineye.cli loads a sibling submodule, not
                    # the package's __init__ (already loaded): no edge to one's own package.
                    if t and not me.startswith(t + "."):
                        out.add(t)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in bound and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                g.private.append(f"{me} reaches the private {node.value.id}.{node.attr}")
        out.discard(me)
        g.edges[me] = out
    return g


def problems(root: Path) -> list[str]:
    """Every breach of the rules above in the package at ``root``, one line each."""
    g = build(root)
    found = list(g.private)
    for me in sorted(g.modules):
        if layer(me) not in RANK:
            found.append(f"{me} is in no ranked layer ({layer(me)!r} is not in RANK)")
    found += [f"MODULE_RANK names {m}, which is not a module of the package"
              for m in sorted(set(MODULE_RANK) - g.modules)]
    for me, targets in sorted(g.edges.items()):
        for t in sorted(targets):
            mine, theirs = RANK.get(layer(me)), RANK.get(layer(t))
            if mine is None or theirs is None:
                continue
            if theirs > mine:
                found.append(f"{me} imports {t} (a layer above)")
            elif theirs == mine and layer(me) != layer(t):
                found.append(f"{me} imports {t} (a sibling layer of the same rank)")
            elif MODULE_RANK.get(t, -1) > MODULE_RANK.get(me, len(MODULE_RANK)):
                found.append(f"{me} imports {t} (a module ranked above it in its layer)")
    found += [f"import cycle: {' -> '.join(c)}" for c in cycles(g)]
    return found


def cycles(g: Graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one
    cycle through it, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []

    def visit(v: str) -> None:  # recursion depth <= number of modules (~100)
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(g.modules):
        if v not in index:
            visit(v)
    return sorted(_one_cycle(g, c) for c in comps)


def _one_cycle(g: Graph, comp: list[str]) -> list[str]:
    """A closed walk start -> ... -> start inside one strongly connected component."""
    start, members = comp[0], set(comp)
    prev = {start: None}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(g.edges.get(v, ())):
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return list(reversed(path)) + [start]
            if w in members and w not in prev:
                prev[w] = v
                queue.append(w)
    return comp  # unreachable for a true component
