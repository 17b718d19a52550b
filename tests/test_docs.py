"""The documentation: the site builds with warnings as errors, every command and every export
has its page, and the README keeps its promises (its test command is the one CI runs).

The build needs the ``docs`` extra (``pip install -e ".[docs]"``). Without it the build tests
are skipped with the reason; where PINEYE_REQUIRE_DOCS=1 (.ci/run sets it, after installing
the extra) its absence is a failure.
"""

from __future__ import annotations

import argparse
import html
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
REQUIRE_DOCS = os.environ.get("PINEYE_REQUIRE_DOCS") == "1"
DOCS_MODULES = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python",
                "mkdocs_jupyter")


def _missing_docs_modules() -> list[str]:
    missing = []
    for name in DOCS_MODULES:
        try:
            if importlib.util.find_spec(name) is None:
                missing.append(name)
        except ModuleNotFoundError:
            missing.append(name)
    return missing


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built by ``mkdocs build --strict`` into a temporary directory."""
    missing = _missing_docs_modules()
    if missing:
        reason = (f"the docs toolchain is not installed ({', '.join(missing)}): "
                  "pip install -e '.[docs]'")
        if REQUIRE_DOCS:
            pytest.fail(reason + " (PINEYE_REQUIRE_DOCS=1: the site build is required here)")
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    # nbconvert finds its templates under <prefix>/share/jupyter; in a virtual environment
    # that reuses the system's site-packages they are under the base prefix
    base = Path(sys.base_prefix) / "share" / "jupyter"
    if base.is_dir():
        env["JUPYTER_PATH"] = os.pathsep.join(
            p for p in (env.get("JUPYTER_PATH", ""), str(base)) if p)
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                           "-f", str(ROOT / "mkdocs.yml"), "-d", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def _text(path: Path) -> str:
    page = path.read_text()
    return html.unescape(" ".join(re.sub(r"<[^>]+>", " ", page).split()))


def _commands():
    """{name: parser} of every pineye command, from the program's own parser."""
    from pineye.cli.run import build_parser

    found = {}
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            primary = {a.dest for a in action._choices_actions}
            found = {n: p for n, p in action.choices.items() if n in primary}
    assert found, "build_parser() has no subcommands?"
    return found


def test_every_command_has_a_page(site):
    for name, parser in _commands().items():
        page = site / "reference" / "cli" / name / "index.html"
        assert page.is_file(), f"pineye {name} has no page in the command-line reference"
        text = _text(page)
        assert f"usage: pineye {name}" in text, name
        for action in parser._actions:
            for flag in action.option_strings:
                assert flag in text, f"pineye {name}: {flag} is not on its page"
            if isinstance(action, argparse._SubParsersAction):
                for sub in action.choices:
                    assert f"usage: pineye {name} {sub}" in text, f"pineye {name} {sub}"


def test_every_export_has_a_page(site):
    import pineye

    for name in pineye.__all__:
        slug = name.strip("_") or name
        page = site / "reference" / "api" / slug / "index.html"
        assert page.is_file(), f"pineye.{name} has no page in the API reference"
        obj = getattr(pineye, name)
        doc = getattr(obj, "__doc__", None) if callable(obj) else None
        if doc and doc.startswith(f"{name}("):
            doc = None  # a dataclass without a docstring of its own: its fields are the page
        if doc:
            first = " ".join(doc.split()[:6])
            first = re.sub(r":\w+:`([^`]*)`", r":\1", first).replace("``", "").replace("`", "")
            assert first.split()[0] in _text(page), f"pineye.{name}: docstring not rendered"


def test_results_pages_are_generated_and_listed(site):
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import build_results
    finally:
        sys.path.pop(0)
    nav = (ROOT / "mkdocs.yml").read_text()
    for piece in build_results.PIECES:
        page = ROOT / "docs" / "results" / f"{piece.name}.md"
        assert page.is_file(), f"run python docs/build_results.py --only {piece.name}"
        # written by the script: from a run (stamped), or its placeholder until the first run
        stamp_line = page.read_text().split("\n")[2]
        assert (stamp_line.startswith("*Generated ")
                or stamp_line == build_results.PLACEHOLDER.format(name=piece.name)), page
        assert f"results/{piece.name}.md" in nav, piece.name
        assert (site / "results" / piece.name / "index.html").is_file()


def test_notebooks_are_in_the_site(site):
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        assert (site / "notebooks" / nb.stem / "index.html").is_file(), nb.name


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)


def test_readme_is_short_and_ci_runs_its_test_command():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 210
    blocks = _readme_commands()
    install_and_test = [b for b in blocks if "pytest" in b]
    assert install_and_test, "the README gives no test command"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert install_and_test[0].strip() in [line.strip() for line in ci]


def test_no_issue_numbers_in_user_facing_text():
    """Neither the hand-written pages nor the generated ones (the CLI's help, the data files
    the parameters page renders) speak of the project's issue numbers."""
    pattern = re.compile(r"\bissues? #?\d+\b", re.I)
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import hooks
    finally:
        sys.path.pop(0)
    texts = {str(p.relative_to(ROOT)): p.read_text()
             for p in [ROOT / "README.md", ROOT / "CHANGELOG.md",
                       *sorted((ROOT / "docs").rglob("*.md"))]}
    texts["parameters page (pineye/data)"] = hooks.parameters_page()
    for name, aliases, help_, parser in hooks.commands():
        texts[f"pineye {name} --help"] = hooks.cli_page(name, aliases, help_, parser)
    for where, text in texts.items():
        found = pattern.findall(text)
        assert not found, f"{where}: {found}"
