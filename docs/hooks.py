"""MkDocs hook: the command-line and API references, generated at build time.

The command-line pages are the ``--help`` of the parsers ``pineye.cli.run.build_parser``
builds (every command, its aliases and its subcommands), so they cannot drift from the
program. The API pages are one ``::: module.name`` (mkdocstrings) per name of
``pineye.__all__``, at the module that defines it. A command or an export added to pineye
gets its page, and its nav entry, at the next build. tests/test_docs.py checks both.

Nothing is written into docs/: the pages are virtual files (``File.generated``).
"""

from __future__ import annotations

import argparse
import os
from contextlib import contextmanager

CLI_MARKER = "GENERATED-CLI"
API_MARKER = "GENERATED-API"
HELP_WIDTH = "100"  # argparse wraps --help at $COLUMNS: a fixed width keeps pages stable


@contextmanager
def _columns(width: str):
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = width
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def _subparsers(parser: argparse.ArgumentParser):
    """[(name, aliases, one-line help, parser)] of a parser's subcommands, in order."""
    out = []
    for action in parser._actions:  # argparse keeps subcommands only here
        if not isinstance(action, argparse._SubParsersAction):
            continue
        helps = {a.dest: a.help or "" for a in action._choices_actions}
        seen = {}
        for name, sub in action.choices.items():
            seen.setdefault(id(sub), [name, [], sub])
            if seen[id(sub)][0] != name:
                seen[id(sub)][1].append(name)
        for name, aliases, sub in seen.values():
            out.append((name, aliases, " ".join(helps.get(name, "").split()), sub))
    return out


def commands() -> list[tuple[str, list[str], str, argparse.ArgumentParser]]:
    """The top-level ``pineye`` commands: (name, aliases, help, parser)."""
    from pineye.cli.run import build_parser

    return _subparsers(build_parser())


def _fence(text: str) -> str:
    return "```text\n" + text.rstrip() + "\n```\n"


def cli_page(name: str, aliases: list[str], help_: str, parser) -> str:
    with _columns(HELP_WIDTH):
        lines = [f"# pineye {name}", ""]
        if help_:
            lines += [help_[0].upper() + help_[1:] + ".", ""]
        if aliases:
            lines += ["Also spelled " + ", ".join(f"`pineye {a}`" for a in aliases) + ".", ""]
        lines += [f"`pineye {name} --help`:", "", _fence(parser.format_help())]
        for sub_name, sub_aliases, sub_help, sub in _subparsers(parser):
            lines += [f"## pineye {name} {sub_name}", ""]
            if sub_help:
                lines += [sub_help[0].upper() + sub_help[1:] + ".", ""]
            if sub_aliases:
                lines += ["Also spelled " + ", ".join(f"`{a}`" for a in sub_aliases) + ".", ""]
            lines += [_fence(sub.format_help())]
    return "\n".join(lines)


def cli_index(cmds) -> str:
    from pineye.cli.run import build_parser

    with _columns(HELP_WIDTH):
        top = build_parser().format_help()
    lines = ["# Command line", "",
             "Generated from the program's own argument parsers at every build of this site: "
             "each page is the command's `--help`.", "",
             "Exit status: 0 on success, 2 for bad input (the message names the value and its "
             "valid range), 3 when the model has no answer for valid input; anything else is "
             "a bug and prints its traceback.", "",
             "| command | what it does |", "|---|---|"]
    for name, aliases, help_, _ in cmds:
        alias = f" ({', '.join(aliases)})" if aliases else ""
        lines.append(f"| [`pineye {name}`]({name}.md){alias} | {help_} |")
    lines += ["", "`pineye --help`:", "", _fence(top)]
    return "\n".join(lines)


def api_names() -> list[tuple[str, str]]:
    """(name, defining module) for every name of ``pineye.__all__``, in its order."""
    import pineye

    out = []
    for name in pineye.__all__:
        if name == "__version__":
            out.append((name, "pineye.version"))
            continue
        obj = getattr(pineye, name)
        module = getattr(obj, "__module__", None)
        if not isinstance(obj, type) and not callable(obj):
            # a constant has no __module__: pineye's table of lazy names says where it is
            # defined; failing that, the shortest-named pineye module that holds it
            module = getattr(pineye, "_LAZY", {}).get(name) or min(
                (m for m, mod in _pineye_modules().items()
                 if mod.__dict__.get(name) is obj and m != "pineye"), key=len)
        out.append((name, module))
    return out


def _pineye_modules():
    import sys

    return {m: mod for m, mod in sys.modules.items()
            if (m == "pineye" or m.startswith("pineye.")) and mod is not None}


def _api_slug(name: str) -> str:
    return name.strip("_") or name


def api_page(name: str, module: str) -> str:
    return f"# `pineye.{name}`\n\nDefined in `{module}`.\n\n::: {module}.{name}\n"


def api_index(names) -> str:
    import pineye

    lines = ["# Python API", "",
             "Every name `import pineye` exports (`pineye.__all__`), one page each, generated "
             "from the docstrings at every build of this site. `import pineye` alone loads no "
             "JAX: the names load on first use.", "",
             "| name | defined in | summary |", "|---|---|---|"]
    for name, module in names:
        obj = getattr(pineye, name)
        doc = (getattr(obj, "__doc__", None) or "") if callable(obj) else ""
        if name == "__version__":
            doc = "The package version."
        summary = " ".join(doc.strip().split("\n\n")[0].split()) if doc else ""
        summary = summary.replace("|", "\\|")
        lines.append(f"| [`{name}`]({_api_slug(name)}.md) | `{module}` | {summary} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- parameters

def _csv_table(text: str) -> str:
    import csv

    notes = [ln.lstrip("#").strip() for ln in text.splitlines() if ln.startswith("#")]
    rows = list(csv.reader(ln for ln in text.splitlines() if ln and not ln.startswith("#")))
    out = []
    if notes:
        out += [" ".join(notes), ""]
    if rows:
        out.append("| " + " | ".join(rows[0]) + " |")
        out.append("|" + "---|" * len(rows[0]))
        out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows[1:]]
    return "\n".join(out) + "\n"


def _json_table(text: str) -> str:
    import json

    rows = []

    def walk(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            rows.append((prefix, " ".join(str(value).split()).replace("|", "\\|")))

    walk("", json.loads(text))
    return "| key | value |\n|---|---|\n" + "\n".join(f"| `{k}` | {v} |" for k, v in rows) + "\n"


def parameters_page() -> str:
    """Every data file of pineye/data (the parameters and their sources), as shipped."""
    from importlib import resources

    data = resources.files("pineye.data")
    lines = ["# Parameters and sources", "",
             "Every data file the model reads, rendered from `pineye/data/` as shipped, at "
             "every build of this site: the values, their units and their sources (in each "
             "file's header or `_source` fields). The bundled patients are in "
             "`pineye/data/patients/` (URDF).", ""]
    files = sorted(f for f in data.iterdir() if f.name.endswith((".csv", ".json")))
    for f in files:
        lines += [f"## {f.name}", ""]
        text = f.read_text()
        lines.append(_csv_table(text) if f.name.endswith(".csv") else _json_table(text))
    return "\n".join(lines)


def _module_title(module: str) -> str:
    return module.removeprefix("pineye.")


def on_config(config):
    cmds = commands()
    names = api_names()
    cli_nav = [{"Overview": "reference/cli/index.md"}]
    cli_nav += [{f"pineye {n}": f"reference/cli/{n}.md"} for n, _, _, _ in cmds]
    groups: dict[str, list] = {}
    for name, module in names:
        groups.setdefault(_module_title(module), []).append(
            {name: f"reference/api/{_api_slug(name)}.md"})
    api_nav = [{"Overview": "reference/api/index.md"}]
    api_nav += [{title: entries} for title, entries in groups.items()]

    def fill(items):
        for item in items:
            if isinstance(item, dict):
                for key, value in item.items():
                    if value == CLI_MARKER:
                        item[key] = cli_nav
                    elif value == API_MARKER:
                        item[key] = api_nav
                    elif isinstance(value, list):
                        fill(value)

    fill(config["nav"])
    return config


def on_files(files, config):
    from mkdocs.structure.files import File  # here: tests import this module without mkdocs

    for name, aliases, help_, parser in commands():
        files.append(File.generated(config, f"reference/cli/{name}.md",
                                    content=cli_page(name, aliases, help_, parser)))
    files.append(File.generated(config, "reference/cli/index.md", content=cli_index(commands())))
    names = api_names()
    for name, module in names:
        files.append(File.generated(config, f"reference/api/{_api_slug(name)}.md",
                                    content=api_page(name, module)))
    files.append(File.generated(config, "reference/api/index.md", content=api_index(names)))
    files.append(File.generated(config, "model-parameters.md", content=parameters_page()))
    return files


