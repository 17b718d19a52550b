"""``pineye bench``: the speed benchmark (:mod:`pineye.cli.benchmark`) from the command line."""

from __future__ import annotations


def cmd_bench(args) -> str:
    from .benchmark import execute

    return execute(args)


#: the commands this module registers: name -> help (pineye.cli.run lists them without
#: building their parsers)
COMMANDS = {"bench": "speed benchmark: cold start, warm plans, a 1,000-patient batch, the "
                     "sensitivity study, gradient-free baseline"}


def register(subparsers) -> None:
    from .benchmark import add_arguments

    p = subparsers.add_parser("bench", help=COMMANDS["bench"])
    add_arguments(p)
    p.set_defaults(func=cmd_bench)
