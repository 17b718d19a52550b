"""Regenerate the results pages of the documentation: run the commands, write what they print.

    python docs/build_results.py               # every piece (see --list)
    python docs/build_results.py --only validation --only myopia
    python docs/build_results.py --list

Every number and figure on the pages under docs/results/ is written here, from the output of
the ``pineye`` commands (and the repository's benchmark scripts) run by the interpreter that
runs this script. Each page is stamped with the date, the versions and the machine. A
command that fails stops the script with its exit status and its error output: a page is
never written from a failed run.

Written: docs/results/NAME.md (one page per piece), docs/results/figures/NAME/*.png,
docs/results/data/NAME/*.csv (the tables too long to show whole), and
docs/results/output/NAME-K.txt (each command's output, which the guides include).
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import io
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
MAX_ROWS = 40          # longer CSV tables are shown in part and linked whole
MAX_COPY_BYTES = 400_000
VERSIONS = ("pineye", "jax", "jaxlib", "numpy", "scipy", "pin", "proxsuite", "opensim",
            "matplotlib")


@dataclass
class Step:
    """One command: ``args`` with {out} (the piece's output directory) and {root} (the
    repository) substituted; ``shown`` is how the page writes it."""
    args: list[str]
    note: str = ""
    show: bool = True    # False: the output is a file the page renders (bench --json)

    def shown(self) -> str:
        words = ["pineye" if a == "{pineye}" else
                 a.replace("{out}", "OUT").replace("{root}/", "").replace("{root}", ".")
                 for a in self.args]
        if words and words[0] == "{python}":
            words[0] = "python"
        return " ".join(words)

    def argv(self, out: Path) -> list[str]:
        argv = []
        for a in self.args:
            if a == "{pineye}":
                argv += [sys.executable, "-m", "pineye"]
            elif a == "{python}":
                argv.append(sys.executable)
            else:
                argv.append(a.replace("{out}", str(out)).replace("{root}", str(ROOT)))
        return argv


@dataclass
class Piece:
    name: str
    title: str
    intro: str
    steps: list[Step]
    summary: object = None   # optional fn(out_dir) -> Markdown written to output/NAME-summary.md
    guide: str = ""          # the guide that explains it
    extra: dict = field(default_factory=dict)


def P(*args, note="", show=True):
    return Step(["{pineye}", *args], note, show)


# --------------------------------------------------------------------------- summaries

def _read_csv(path: Path) -> list[dict]:
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    return list(csv.DictReader(io.StringIO("\n".join(lines))))


def validation_summary(out: Path) -> str:
    """One row per scored clinical dose: interval, the model's r*, the error, the command."""
    rows = _read_csv(out / "validation.csv")
    lines = ["| case | PD | clinical interval (mm) | model r* (mm) | distance to the interval "
             "(mm) | inside | command |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("scored", "").lower() not in ("yes", "true", "1"):
            continue
        try:
            case = f"{r['procedure']} {r['muscle']} ({r['kind']})"
            lines.append(f"| {case} | {r['pd_clinical']} | [{r['min_mm']}, {r['max_mm']}] | "
                         f"{float(r['predicted_mm']):.2f} | {float(r['error_mm']):.2f} | "
                         f"{r['inside']} | `pineye validate` |")
        except (KeyError, ValueError) as exc:
            raise SystemExit(f"validation.csv changed its columns ({exc!r}): update "
                             "validation_summary in docs/build_results.py") from exc
    if len(lines) == 2:
        raise SystemExit("validation.csv has no scored rows: its columns changed?")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the pieces

EXAMPLES = "{root}/examples"
PIECES = [
    Piece("plan", "Plan output",
          "The main job: a 25 PD exotropia and a 20 PD esotropia on the bundled emmetropic "
          "right eye, and the plant they are planned on. The step times include the first "
          "call's compilation.",
          [P("plan", "--deviation", "25", "--exo"),
           P("plan", "--deviation", "20", "--eso"),
           P("describe")],
          guide="guides/plan.md"),
    Piece("validation", "Clinical validation",
          "Planned recessions of the bundled emmetropic eye against the clinical dose "
          "intervals shipped in `pineye/data/clinical_intervals.csv` (with their sources).",
          [P("validate", "--out", "{out}")], summary=validation_summary,
          guide="validation.md"),
    Piece("myopia", "Myopia",
          "Recession against deviation for the emmetropic and the shipped -3, -6 and -9 D "
          "eyes: lateral rectus for exotropia, then medial rectus for esotropia.",
          [P("study", "myopia", "--out", "{out}/exo"),
           P("study", "myopia", "--kind", "eso", "--out", "{out}/eso")],
          guide="guides/myopic-eye.md"),
    Piece("assumptions", "Myopic-eye assumptions",
          "Each modelling choice of a generated myopic eye, planned like with like: the "
          "myopic minus the emmetropic dose (> 0 is the clinical direction).",
          [P("study", "assumptions", "--out", "{out}")], guide="guides/myopic-eye.md"),
    Piece("sensitivity", "Sensitivity",
          "Univariate +-1 SD sensitivity of the planned recession to the anatomical "
          "parameters of `pineye/data/sensitivity_parameters.csv`, every eye and deviation.",
          [P("study", "sensitivity", "--out", "{out}")], guide="guides/studies.md"),
    Piece("uncertainty", "Decisions under uncertainty",
          "The post-operative deviation of each 0.5 mm dose option over drawn eyes, for one "
          "and two muscles, and the nine-gaze band.",
          [P("plan", "--deviation", "25", "--exo", "--uncertainty", "--plot",
             "{out}/uncertainty.png"),
           P("plan", "--deviation", "25", "--exo", "--uncertainty", "--patient",
             "{root}/pineye/data/patients/myopic_-9D.urdf"),
           P("plan", "--deviation", "25", "--exo", "--procedure", "bilateral",
             "--uncertainty"),
           P("ninegaze", "--deviation", "25", "--exo", "--uncertainty")],
          guide="guides/uncertainty.md"),
    Piece("measured", "Measured fields of gaze",
          "Plans from measured nine-position tables (the illustrative files in `examples/`, "
          "made up for the documentation, not patients' data).",
          [P("plan", "--exo", "--measurements", f"{EXAMPLES}/basic_exotropia_nine.csv"),
           P("plan", "--eso", "--measurements", f"{EXAMPLES}/lr_paresis.csv",
             "--pathology", "paretic"),
           P("plan", "--eso", "--measurements", f"{EXAMPLES}/lr_paresis.csv",
             "--pathology", "overacting")],
          guide="guides/measured.md"),
    Piece("procedures", "Two-muscle plans",
          "Bilateral recession and recess-resect, with their lateral incomitance.",
          [P("plan", "--deviation", "35", "--exo", "--procedure", "bilateral"),
           P("plan", "--deviation", "25", "--exo", "--procedure", "recess-resect"),
           P("plan", "--deviation", "30", "--eso", "--procedure", "bilateral")],
          guide="guides/procedures.md"),
    Piece("clinical", "Nine gazes and Hess charts",
          "The nine diagnostic positions before and after surgery, and the Hess-Lancaster "
          "charts.",
          [P("ninegaze", "--deviation", "25", "--exo"),
           P("ninegaze", "--deviation", "25", "--exo", "--procedure", "recess-resect"),
           P("ninegaze", "--deviation", "20", "--eso", "--pathology", "paretic"),
           P("hess", "--deviation", "25", "--exo", "--out", "{out}")],
          guide="guides/plan.md"),
    Piece("comitance", "Field of gaze after surgery",
          "How a surgery's correction spreads over the field: the drift and its mechanism, "
          "by torque source, for the two readings of a comitant deviation.",
          [P("study", "comitance", "--deviation", "25", "--exo")],
          guide="validation.md"),
    Piece("plantchecks", "Plant checks",
          "Passive stiffness, forced duction and Collins' tensions of the plant.",
          [P("study", "plantchecks")], guide="validation.md"),
    Piece("activations", "Activations over the field",
          "Activations and muscle forces over the field of gaze, against Collins' "
          "measured tensions.",
          [P("study", "activations", "--out", "{out}")], guide="guides/studies.md"),
    Piece("calibration", "Calibration",
          "The planning tone refitted to the emmetropic clinical intervals (a dry run: no "
          "calibration file is written).",
          [P("calibrate", "--dry-run", "--report", "{out}")], guide="guides/calibration.md"),
    Piece("opensim", "OpenSim",
          "A patient exported as an OpenSim model and the public UPAT v4 eye imported as a "
          "patient; then OpenSim 4 as an independent oracle of the plant and of a replayed "
          "plan.",
          [P("export", "--osim", "{out}/emmetropic.osim"),
           P("import", "--osim",
             "{root}/pineye/data/upat_v4/UPAT_Eye_Model_Passive_Pulleys_v4.osim",
             "--out", "{out}/upat.urdf"),
           P("describe", "--patient", "{out}/upat.urdf"),
           Step(["{python}", "{root}/benchmarks/opensim_oracle.py"])],
          guide="guides/opensim.md"),
    Piece("performance", "Performance",
          "`pineye bench`: cold start, warm plans, a 1,000-patient batch, the uncertainty of "
          "one plan, the sensitivity study and the gradient-free baseline. Timings move "
          "with the machine and its load; every run prints its own.",
          [P("bench", "--cold-repeats", "1")], guide="getting-started.md"),
]
BY_NAME = {p.name: p for p in PIECES}
GUIDE_TITLES = {"guides/plan.md": "Plan a deviation", "validation.md": "Validation and limitations",
                "guides/myopic-eye.md": "A myopic eye", "guides/studies.md": "Studies",
                "guides/uncertainty.md": "Dose under uncertainty",
                "guides/measured.md": "Plan from a nine-position measurement",
                "guides/procedures.md": "Two-muscle plans", "guides/calibration.md": "Calibration",
                "guides/opensim.md": "OpenSim export and import",
                "getting-started.md": "Getting started"}


# --------------------------------------------------------------------------- rendering

def sanitize(text: str, out: Path) -> str:
    """Paths of this machine out of the text: OUT, the repository, the package, home."""
    import pineye

    pkg = str(Path(pineye.__file__).resolve().parent)
    for real, shown in ((str(out), "OUT"), (pkg, "pineye"), (str(ROOT) + "/", ""),
                        (str(ROOT), "."), (str(Path.home()), "~"), (tempfile.gettempdir(), "TMP")):
        text = text.replace(real, shown)
    return text


def stamp() -> str:
    from importlib import metadata

    versions = []
    for name in VERSIONS:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", "pineye"], cwd=ROOT, capture_output=True, text=True
                               ).stdout.strip()
        commit = f"commit {commit}" + (" with local changes to pineye/" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        commit = "not a git checkout"
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    when = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"Generated {when} by `python docs/build_results.py`; {commit}; "
            f"python {platform.python_version()}, {', '.join(versions)}; "
            f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}.")


def csv_table(path: Path, rel_link: str | None) -> str:
    text = path.read_text()
    notes = [ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#")]
    rows = list(csv.reader(ln for ln in text.splitlines() if ln and not ln.startswith("#")))
    if not rows:
        return ""
    head, body = rows[0], rows[1:]
    out = []
    if notes:
        out += ["", *(f"> {n}  " for n in notes), ""]
    out.append("| " + " | ".join(head) + " |")
    out.append("|" + "---|" * len(head))
    for r in body[:MAX_ROWS]:
        out.append("| " + " | ".join(c.replace("|", "\\|") for c in r) + " |")
    if len(body) > MAX_ROWS:
        where = f": [{path.name}]({rel_link})" if rel_link else ""
        out += ["", f"(The first {MAX_ROWS} of {len(body)} rows; the whole table{where}.)"]
    return "\n".join(out) + "\n"


def json_table(path: Path) -> str:
    """A JSON document as a two-column table of its leaves (load averages left out)."""
    data = json.loads(path.read_text())
    rows = []

    def walk(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                if "load" in str(k).lower():
                    continue
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for i, v in enumerate(value):
                label = v.get("metric") or v.get("name") or str(i)
                walk(f"{prefix}[{label}]", {k: x for k, x in v.items()
                                             if k not in ("metric", "name")})
        else:
            if isinstance(value, float):
                value = f"{value:.6g}"
            rows.append((prefix, str(value).replace("|", "\\|")))

    walk("", data)
    return "| key | value |\n|---|---|\n" + "\n".join(f"| `{k}` | {v} |" for k, v in rows) + "\n"


def run_piece(piece: Piece) -> float:
    t0 = time.perf_counter()
    figs = RESULTS / "figures" / piece.name
    data = RESULTS / "data" / piece.name
    outputs = RESULTS / "output"
    with tempfile.TemporaryDirectory(prefix=f"pineye-results-{piece.name}-") as tmp:
        out = Path(tmp) / "out"
        out.mkdir()
        work = Path(tmp) / "work"
        work.mkdir()
        env = dict(os.environ, MPLBACKEND="Agg", COLUMNS="100")
        texts = []
        for k, step in enumerate(piece.steps, 1):
            print(f"[{piece.name}] $ {step.shown()}", flush=True)
            t = time.perf_counter()
            proc = subprocess.run(step.argv(out), cwd=work, env=env, capture_output=True,
                                  text=True)
            print(f"[{piece.name}]   exit {proc.returncode} after {time.perf_counter() - t:.0f} s",
                  flush=True)
            if proc.returncode != 0:
                sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-8000:])
                raise SystemExit(f"build_results: `{step.shown()}` failed with exit status "
                                 f"{proc.returncode}; no page written for {piece.name}")
            texts.append(sanitize(proc.stdout, out))
        # every check passed: replace the piece's previous outputs
        for d in (figs, data):
            shutil.rmtree(d, ignore_errors=True)
        outputs.mkdir(parents=True, exist_ok=True)
        for old in outputs.glob(f"{piece.name}-*"):
            old.unlink()
        lines = [f"# {piece.title}", "", f"*{stamp()}*", "", piece.intro, ""]
        if piece.guide:
            lines += [f"Explained in [{GUIDE_TITLES.get(piece.guide, piece.guide)}]"
                      f"(../{piece.guide}).", ""]
        if piece.summary is not None:
            summary = piece.summary(out)
            (outputs / f"{piece.name}-summary.md").write_text(summary)
            lines += ["## Summary", "", summary, ""]
        for k, (step, text) in enumerate(zip(piece.steps, texts), 1):
            if step.show:  # a file the page renders (bench --json) is not kept raw
                (outputs / f"{piece.name}-{k}.txt").write_text(f"$ {step.shown()}\n{text}")
            lines += [f"## `{step.shown()}`", ""]
            if step.note:
                lines += [step.note, ""]
            if step.show:
                lines += ["```text", f"$ {step.shown()}", text.rstrip(), "```", ""]
        files = sorted(p for p in out.rglob("*") if p.is_file())
        for path in files:
            rel = path.relative_to(out)
            label = str(rel)
            if path.suffix == ".png":
                figs.mkdir(parents=True, exist_ok=True)
                dest = figs / label.replace("/", "_")
                shutil.copy2(path, dest)
                lines += [f"### {label}", "",
                          f"![{label}](figures/{piece.name}/{dest.name})", ""]
            elif path.suffix == ".csv":
                link = None
                n_rows = sum(1 for ln in path.read_text().splitlines()
                             if ln and not ln.startswith("#")) - 1
                if n_rows > MAX_ROWS and path.stat().st_size <= MAX_COPY_BYTES:
                    data.mkdir(parents=True, exist_ok=True)
                    dest = data / label.replace("/", "_")
                    dest.write_text(sanitize(path.read_text(), out))
                    link = f"data/{piece.name}/{dest.name}"
                tmp_csv = Path(tmp) / "shown.csv"
                tmp_csv.write_text(sanitize(path.read_text(), out))
                lines += [f"### {label}", "", csv_table(tmp_csv, link).replace(
                    "shown.csv", path.name), ""]
            elif path.suffix == ".json":
                lines += [f"### {label}", "", json_table(path), ""]
            else:
                lines += [f"Also written: `OUT/{label}`.", ""]
        (RESULTS / f"{piece.name}.md").write_text("\n".join(lines).rstrip() + "\n")
    return time.perf_counter() - t0


PLACEHOLDER = "*Not generated yet: `python docs/build_results.py --only {name}` writes this page.*"


def write_placeholders() -> None:
    """A page for every piece that has none from a run yet (the site's nav lists them all)."""
    for p in PIECES:
        page = RESULTS / f"{p.name}.md"
        if page.is_file() and "*Generated " in page.read_text():
            continue
        page.write_text(f"# {p.title}\n\n{PLACEHOLDER.format(name=p.name)}\n\n{p.intro}\n")


def write_index() -> None:
    lines = ["# Results", "",
             "Every page in this section is written by `python docs/build_results.py`, which "
             "runs the commands below and writes what they print, their tables and their "
             "figures; each page says when, with which versions and on which machine. "
             "Nothing here is typed by hand. Regenerate one page with "
             "`python docs/build_results.py --only NAME`.", "",
             "| page | NAME | commands |", "|---|---|---|"]
    for p in PIECES:
        cmds = "<br>".join(f"`{s.shown()}`" for s in p.steps)
        lines.append(f"| [{p.title}]({p.name}.md) | `{p.name}` | {cmds} |")
    (RESULTS / "index.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", metavar="NAME", choices=list(BY_NAME),
                        help="regenerate only this piece (repeatable); default: all")
    parser.add_argument("--list", action="store_true", help="list the pieces and exit")
    args = parser.parse_args(argv)
    if args.list:
        for p in PIECES:
            print(f"{p.name:12s} " + "; ".join(s.shown() for s in p.steps))
        return 0
    names = args.only or list(BY_NAME)
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_index()
    write_placeholders()
    t0 = time.perf_counter()
    for name in names:
        took = run_piece(BY_NAME[name])
        print(f"[{name}] page written in {took:.0f} s", flush=True)
    print(f"build_results: {len(names)} piece(s) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
