"""Output files, written safely: the one rule for every file pineye writes (plans, figures,
patient files, OpenSim models, studies' CSVs and figures, calibration and benchmark JSON).

- :func:`check_outputs` refuses, before anything is computed or written, with an
  :class:`~pineye.errors.OutputExistsError` (an InputError) or an InputError: an output
  directory that is not a directory (or a dangling symlink); an output name that is not a
  plain file name; an output that is a **symlink** (dangling or not, wherever it points: pineye
  never writes through one, nor replaces one), a directory, a device, a FIFO or a socket (even
  with ``force``); and an existing regular file without ``force``. It has no side effects.
- :func:`writing` is the transaction: it checks, creates the output directory (and only
  then), yields temporary paths (in a private directory inside the output directory, with
  the outputs' own names, so matplotlib and friends infer the format), checks again, and on
  success renames each into place with ``os.replace`` (atomic: a reader sees the old file or the new one, never half of one). On
  any exception the temporary directory, and any output directory it created, are removed; an
  ``OSError`` of the writing (disk full, permission denied) is raised as an InputError
  naming the output.
- :func:`write_text`, :func:`write_bytes` and :func:`save_figure` write one file that way.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import InputError, OutputExistsError, PineyeError
from .inputs import MAX_NAME_CHARS, user_path


def _kind(mode: int) -> str | None:
    """What a non-regular file is, or None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISLNK(mode):
        return "a symlink"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_outputs(out_dir, names, force: bool = False) -> dict[str, Path]:
    """Paths (name -> out_dir/name) of a command's outputs, every one checked (see module
    docstring); OutputExistsError or InputError names the first problem. Writes nothing."""
    out = user_path(out_dir, "output directory")
    try:
        st = os.stat(out)
    except FileNotFoundError:
        if os.path.islink(out):
            raise InputError(f"output directory {out} is a dangling symlink") from None
        st = None
    except OSError as exc:
        raise InputError(f"output directory {out} cannot be used: {exc.strerror}") from None
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise OutputExistsError(f"{out} exists and is not a directory")
    paths = {}
    for name in names:
        if (not isinstance(name, str) or not name or os.sep in name or name in (".", "..")
                or "\x00" in name or len(name) > MAX_NAME_CHARS - 16):
            raise InputError(f"output name {name!r} is not a plain file name of at most "
                             f"{MAX_NAME_CHARS - 16} characters")
        p = out / name
        try:
            lst = os.lstat(p)
        except FileNotFoundError:
            lst = None
        except OSError as exc:
            raise InputError(f"output {p} cannot be used: {exc.strerror}") from None
        if lst is not None:
            kind = _kind(lst.st_mode)
            if kind is not None:
                raise OutputExistsError(f"{p} is {kind}; pineye writes regular files only and "
                                        "does not replace or write through it (even with "
                                        "--force)")
            if not force:
                raise OutputExistsError(f"{p} already exists; pass --force (force=True) to "
                                        "overwrite it")
        paths[name] = p
    return paths


def _make_dirs(out: Path) -> list[Path]:
    """Create ``out`` and its missing parents; return the ones created, deepest first."""
    created = []
    p = out
    while not p.exists() and not p.is_symlink():
        created.append(p)
        if p.parent == p:
            break
        p = p.parent
    try:
        for d in reversed(created):
            d.mkdir()
    except OSError as exc:
        for d in created:
            try:
                d.rmdir()
            except OSError:
                pass
        raise InputError(f"output directory {out} cannot be made: {exc.strerror}") from None
    return created


@contextmanager
def writing(out_dir, names, force: bool = False):
    """Transaction over a command's outputs: ``with writing(out, names, force) as tmp:`` write
    each ``tmp[name]`` (a path in a private temporary directory inside ``out``, not yet
    existing, with the output's own name); on success each written one is renamed to
    ``out/name``. Outputs not written in the block are skipped. See the module docstring."""
    names = list(names)
    paths = check_outputs(out_dir, names, force)
    out = Path(out_dir)
    created = _make_dirs(out)
    tmpdir = None
    try:
        try:
            tmpdir = Path(tempfile.mkdtemp(dir=out, prefix=".pineye-"))
            yield {name: tmpdir / name for name in paths}
            paths = check_outputs(out_dir, names, force)  # nothing appeared meanwhile
            for name, target in paths.items():
                tmp = tmpdir / name
                try:
                    mode = os.lstat(tmp).st_mode
                except FileNotFoundError:
                    continue
                if not stat.S_ISREG(mode):
                    raise InputError(f"output {target} was not written as a regular file")
                os.replace(tmp, target)
        except PineyeError:
            raise
        except OSError as exc:
            raise InputError(f"writing to {out} failed: {exc.strerror or exc}") from None
    finally:
        if tmpdir is not None:
            shutil.rmtree(tmpdir, ignore_errors=True)
        for d in created:  # deepest first; only directories we made, only if left empty
            try:
                d.rmdir()
            except OSError:
                break


def _file_path(path, what: str) -> Path:
    """A file path (not one ending in a separator: that names a directory)."""
    p = user_path(path, what)
    raw = os.fspath(path)
    if raw.endswith(os.sep) or (os.altsep and raw.endswith(os.altsep)) or p.name in ("", ".", ".."):
        raise InputError(f"{what} {raw!r} names a directory, not a file")
    return p


@contextmanager
def output_file(path, force: bool = False, what: str = "output file"):
    """``with output_file(path, force) as tmp:`` write ``tmp`` (a temporary path beside
    ``path``, same name); on success it replaces ``path`` (see :func:`writing`)."""
    p = _file_path(path, what)
    with writing(p.parent, [p.name], force) as tmp:
        yield tmp[p.name]


def check_output_file(path, force: bool = False, what: str = "output file") -> Path:
    """``path`` checked as an output (see :func:`check_outputs`) before any work; writes
    nothing."""
    p = _file_path(path, what)
    return check_outputs(p.parent, [p.name], force)[p.name]


def write_bytes(path, data: bytes, force: bool = False, what: str = "output file") -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring)."""
    p = _file_path(path, what)
    with output_file(p, force, what) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return p


def write_text(path, text: str, force: bool = False, what: str = "output file") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see the module docstring)."""
    if not isinstance(text, str):
        raise InputError(f"{what}: the text to write must be a str, got {type(text).__name__}")
    try:
        data = text.encode("utf-8")
    except UnicodeEncodeError as exc:  # a lone surrogate
        raise InputError(f"{what}: the text cannot be written as UTF-8 ({exc})") from None
    return write_bytes(path, data, force, what)


def save_figure(fig, path, force: bool = False, what: str = "figure", **savefig_kw) -> Path:
    """Save a matplotlib figure to ``path`` atomically (the format from its extension)."""
    p = _file_path(path, what)
    with output_file(p, force, what) as tmp:
        try:
            fig.savefig(tmp, **savefig_kw)
        except (ValueError, TypeError) as exc:  # an unknown format (extension), a bad dpi
            raise InputError(f"{what} {p} cannot be saved: {exc}") from None
    return p


__all__ = ["check_outputs", "check_output_file", "writing", "output_file", "write_bytes",
           "write_text", "save_figure"]
