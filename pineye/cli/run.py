"""The ``pineye`` command line: a thin layer over the API that parses, calls and prints.

Exit status: 0 on success; 2 on bad input (an :class:`~pineye.errors.InputError`, a file that
exists without ``--force`` or cannot be read, or argparse's own usage errors); 3 when the model
has no answer (:class:`~pineye.errors.NoSolutionError`). The message names the problem on one
line of standard error. Anything else (a :class:`~pineye.errors.SolverError`, a bug) shows its
traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import EXIT_BAD_INPUT, EXIT_NO_SOLUTION
from ..errors import InputError, NoSolutionError

COMMAND_MODULES = ("patients", "interop", "clinical", "studies", "bench")
PLUGIN_GROUP = "pineye.commands"  # entry points: register(subparsers) of a layer above the CLI


class UsageError(Exception):
    """argparse's own usage error, raised instead of printing the usage and exiting, so that
    the command line reports it on one line like every other bad input."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors raise :class:`UsageError` (sub-parsers inherit
    the class)."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message}")


def requested_command(argv: list[str]) -> str:
    """The command named on the command line ("" when none is: ``pineye --help``)."""
    for token in argv:
        if token == "--":
            break
        if not token.startswith("-"):
            return token
    return ""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """pineye's parser. ``only`` (a command name, or "" for none) builds the arguments of
    that command alone and lists the others by name and help: what a command line needs,
    without importing the modules (and JAX) behind the other commands' options. None (the
    default) builds every command's arguments."""
    parser = Parser(prog="pineye", description=(
        "Strabismus surgery planned from a static, differentiable model of the eye."))
    sub = parser.add_subparsers(dest="command", required=True)
    # Each command module adds its parsers (register(subparsers)); a parser's func returns
    # the text to print. COMMANDS (name -> help) and ALIASES list them without building them.
    import importlib

    for name in COMMAND_MODULES:
        module = importlib.import_module(f"pineye.cli.{name}")
        aliases = getattr(module, "ALIASES", {})
        names = set(module.COMMANDS) | {a for al in aliases.values() for a in al}
        if only is None or only in names:
            module.register(sub)
            continue
        for command, help_text in module.COMMANDS.items():
            sub.add_parser(command, aliases=list(aliases.get(command, ())), help=help_text)
    from importlib.metadata import entry_points

    for plugin in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        plugin.load()(sub)
    return parser


def _one_line(message: str) -> str:
    return " ".join(message.split())


# Flags every command shares, checked before the command runs (the API checks them again,
# with the same validators): finite numbers in their ranges.
FINITE_FLAGS = ("deviation", "recession", "cap", "refraction", "axial_length", "share",
                "resect_cap", "lateral", "vertical", "inner", "outer", "grid", "tone",
                "grid_step", "step", "pd_min", "pd_max", "large_angle", "tornado_pd", "limit")


def check_flags(args) -> None:
    """InputError naming the first shared flag that is not a finite number."""
    from ..checks import number

    for name in FINITE_FLAGS:
        value = getattr(args, name, None)
        if isinstance(value, float):
            number(value, f"--{name.replace('_', '-')}")
        elif isinstance(value, list):
            for v in value:
                if isinstance(v, float):
                    number(v, f"--{name.replace('_', '-')}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=requested_command(argv))
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
        return EXIT_BAD_INPUT
    from .compile_cache import enable_for_command_line

    if args.command != "bench":  # the benchmark measures compilation; it must not skip it
        enable_for_command_line()
    try:
        check_flags(args)
        out = args.func(args)
    except NoSolutionError as exc:
        print(_one_line(f"pineye {args.command}: no solution: {exc}"), file=sys.stderr)
        return EXIT_NO_SOLUTION
    except (InputError, OSError) as exc:  # OSError: a file that exists, or cannot be read
        print(_one_line(f"pineye {args.command}: error: {exc}"), file=sys.stderr)
        return EXIT_BAD_INPUT
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
