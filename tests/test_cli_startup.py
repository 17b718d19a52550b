"""The command line builds only what the command needs: ``pineye --help`` and ``pineye plan
--help`` import neither JAX nor the model, and the commands listed without being built are
the ones the full parser builds."""

import subprocess
import sys

import pytest

from pineye.cli.run import build_parser, requested_command

PROBE = ("import sys, contextlib, io\n"
         "from pineye.cli import main\n"
         "with contextlib.redirect_stdout(io.StringIO()):\n"
         "    try:\n"
         "        main(sys.argv[1:])\n"
         "    except SystemExit:\n"
         "        pass\n"
         "heavy = sorted(m for m in ('jax', 'numpy', 'pinocchio', 'scipy', 'matplotlib',\n"
         "               'proxsuite', 'opensim', 'starlette') if m in sys.modules)\n"
         "print(' '.join(heavy))\n")


@pytest.mark.parametrize("argv", [["--help"], ["plan", "--help"], ["ninegaze", "--help"]])
def test_help_imports_no_model(argv):
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "", f"pineye {' '.join(argv)} imported {out.strip()}"


def _subcommands(parser):
    action = next(a for a in parser._actions if a.dest == "command")
    helps = {c.dest: c.help for c in action._choices_actions}
    return set(action.choices), helps


def test_listed_commands_are_the_built_ones():
    full_names, full_help = _subcommands(build_parser())
    for only in ("", "plan", "gaze", "bench"):
        names, helps = _subcommands(build_parser(only=only))
        assert names == full_names
        assert helps == full_help


def test_requested_command():
    assert requested_command(["--help"]) == ""
    assert requested_command(["plan", "--deviation", "25", "--exo"]) == "plan"
    assert requested_command([]) == ""
