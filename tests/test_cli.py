"""The command line: the README's main command, JSON output, clear errors, exit status."""

import json
import subprocess
import sys

import pytest

from pineye.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_readme_main_command_in_a_fresh_process():
    r = subprocess.run([sys.executable, "-m", "pineye", "plan", "--deviation", "25", "--exo"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "recession of LR" in r.stdout and "nan" not in r.stdout.lower()


def test_plan_json(capsys):
    code, out, _ = run(capsys, "plan", "--deviation", "20", "--exo", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["muscle"] == "LR" and d["deviation_pd"] == 20


def test_simulate(capsys):
    code, out, _ = run(capsys, "simulate", "--recession", "8.5", "--deviation", "25", "--exo")
    assert code == 0 and "after:" in out


def test_describe_text_and_json(capsys):
    code, out, _ = run(capsys, "describe")
    assert code == 0 and "torque-axis tilt" in out and "LR" in out
    code, out, _ = run(capsys, "describe", "--json", "--pulleys", "fixed")
    d = json.loads(out)
    assert d["pulleys"] == "fixed"
    assert d["muscles"]["LR"]["actions"]["horizontal"] == "abducts"


@pytest.mark.parametrize("argv,needle", [
    (["plan", "--deviation", "-5", "--exo"], "positive"),
    (["plan", "--deviation", "900", "--exo"], "beyond"),
    (["plan", "--deviation", "20", "--exo", "--muscle", "SO"], "would not correct"),
    (["plan", "--deviation", "20", "--exo", "--muscle", "QQ"], "unknown muscle"),
    (["plan", "--deviation", "20", "--exo", "--patient", "/no/such/file.urdf"], "does not exist"),
    (["simulate", "--recession", "12", "--deviation", "25", "--exo"], "safety cap"),
])
def test_bad_input_exits_non_zero_with_a_message(capsys, argv, needle):
    code, out, err = run(capsys, *argv)
    assert code == 2 and needle in err and out == ""


@pytest.mark.parametrize("argv", [
    ["plan", "--deviation", "20", "--exo", "--eso"],
    ["plan", "--deviation", "20"],
    ["plan", "--deviation", "nan", "--exo"],
    ["plan", "--deviation", "lots", "--exo"],
])
def test_malformed_command_lines(capsys, argv):
    # usage errors exit 2 with one line on standard error, like every other bad input
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "error" in err


def test_unreadable_patient(capsys, tmp_path):
    f = tmp_path / "broken.urdf"
    f.write_text("<robot name='x'><link name='globe'/>")
    code, _, err = run(capsys, "plan", "--deviation", "20", "--exo", "--patient", str(f))
    assert code == 2 and "not well-formed XML" in err


SIX_DEFAULT_PLANS = [(kind, procedure) for kind in ("exo", "eso")
                     for procedure in ("unilateral", "bilateral", "recess-resect")]


@pytest.mark.parametrize("kind,procedure", SIX_DEFAULT_PLANS)
def test_every_default_plan_runs_from_the_cli(kind, procedure, capsys):
    """exo/eso x unilateral/bilateral/recess-resect, with no flag but the deviation: each plans
    and names its operated muscles (a shipped, sourced cap for every muscle it touches)."""
    deviation = "25" if kind == "exo" else "20"
    argv = ["plan", "--deviation", deviation, f"--{kind}", "--procedure", procedure]
    assert main(argv) == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    operated = "LR" if kind == "exo" else "MR"
    assert f"{operated} recession" in text or f"recession of {operated}" in text
    if procedure == "recess-resect":
        assert ("MR" if kind == "exo" else "LR") + " resection" in text
    assert main([*argv, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["kind"] == kind


def test_public_api_in_a_fresh_process():
    """`import pineye` changes nothing (no JAX, no float64) until a name is used; the README's
    one-liner plans; __all__ lists only names that exist."""
    code = (
        "import sys, pineye\n"
        "assert 'jax' not in sys.modules, 'import pineye imported JAX'\n"
        "for name in pineye.__all__: getattr(pineye, name)\n"
        "import jax\n"
        "assert jax.config.jax_enable_x64\n"
        "p = pineye.plan(deviation_pd=25, kind='exo')\n"
        "assert isinstance(p, pineye.Plan) and 8.0 <= p.rounded_recession_mm <= 10.0\n"
        "try:\n"
        "    pineye.plan(deviation_pd=80, kind='exo', pathology='paretic')\n"
        "except pineye.NoSolutionError as e:\n"
        "    assert e.status.name == 'AT_BOUND' and e.solver == 'force_ratio'\n"
        "    assert e.value == 80 and 0 < e.bound < 80\n"
        "else:\n"
        "    raise AssertionError('80 PD planned')\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
