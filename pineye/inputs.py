"""Input files, read safely: the one rule for every file pineye reads from a user (patient
files, OpenSim models, clinical tables, measurements, saved plans, calibration and parameter
files).

- :func:`user_path` accepts a ``str`` or ``os.PathLike`` (not bytes, not None, not a number),
  not empty, without NUL bytes, at most 4096 characters and no component over 255.
- :func:`read_user_file` reads a **regular file** only, at most ``max_bytes`` (default
  4 MiB; a patient file is ~10 kB): a directory, a device (``/dev/zero``), a FIFO, a socket, a
  missing path, a symlink loop or a name too long is refused with an
  :class:`~pineye.errors.InputError` before anything is read. The file is opened with
  ``O_NONBLOCK`` and checked again on the open descriptor (a FIFO swapped in after the check
  cannot block), and at most ``max_bytes + 1`` bytes are read: the time and memory a read
  takes are bounded by the cap.
- :func:`parse_xml` parses XML text with no document type declaration: a ``<!DOCTYPE``
  or ``<!ENTITY`` (external entities, XXE, the "billion laughs" expansion) is refused before
  the parser sees it; XInclude is never processed (ElementTree does not).
"""

from __future__ import annotations

import errno
import os
import re
import stat
import xml.etree.ElementTree as ET
from pathlib import Path

from .errors import InputError

MAX_INPUT_FILE_BYTES = 4 * 1024 * 1024  # a patient file is ~10 kB, a clinical table ~5 kB
MAX_PATH_CHARS = 4096  # PATH_MAX on Linux
MAX_NAME_CHARS = 255  # NAME_MAX on Linux (one path component)


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def user_path(value, what: str) -> Path:
    """A filesystem path from a str or os.PathLike: no NUL byte, not empty, not too long."""
    if isinstance(value, os.PathLike):
        try:
            value = os.fspath(value)
        except Exception:  # noqa: BLE001 - a foreign __fspath__ that fails
            raise InputError(f"{what} must be a file path, got {_shown(value)}") from None
    if not isinstance(value, str):
        raise InputError(f"{what} must be a file path (str or os.PathLike), got "
                         f"{_shown(value)}")
    if not value.strip() or "\x00" in value:
        raise InputError(f"{what} must be a non-empty path without NUL bytes, got "
                         f"{_shown(value)}")
    if len(value) > MAX_PATH_CHARS or any(len(part) > MAX_NAME_CHARS
                                          for part in value.split(os.sep)):
        raise InputError(f"{what} is too long (more than {MAX_PATH_CHARS} characters, or a "
                         f"name over {MAX_NAME_CHARS}): {_shown(value)}")
    return Path(value)


def _os_problem(exc: OSError) -> str:
    if exc.errno == errno.ELOOP:
        return "is a symlink loop"
    if exc.errno == errno.ENAMETOOLONG:
        return "has a name too long"
    if exc.errno == errno.ENOTDIR:
        return "has a parent that is not a directory"
    if exc.errno == errno.EACCES:
        return "is not readable (permission denied)"
    return f"cannot be read: {exc.strerror or exc}"


def regular_file(path, what: str = "file", *, max_bytes: int = MAX_INPUT_FILE_BYTES,
                 error: type[Exception] = InputError) -> Path:
    """``path`` checked to be an existing regular file of at most ``max_bytes`` (following
    symlinks), else ``error`` naming the problem. Reads nothing."""
    p = user_path(path, what)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise error(f"{what} {p} does not exist") from None
    except OSError as exc:
        raise error(f"{what} {p} {_os_problem(exc)}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{what} {p} is a directory, not a regular file")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {p} is not a regular file (a device, a FIFO or a socket)")
    if st.st_size > max_bytes:
        raise error(f"{what} {p} is {st.st_size} bytes, more than the {max_bytes} accepted")
    return p


def read_user_bytes(path, what: str = "file", *, max_bytes: int = MAX_INPUT_FILE_BYTES,
                    error: type[Exception] = InputError) -> bytes:
    """The bytes of a user's input file (see the module docstring for what is refused)."""
    p = regular_file(path, what, max_bytes=max_bytes, error=error)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise error(f"{what} {p} {_os_problem(exc)}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # swapped since the stat
            raise error(f"{what} {p} is not a regular file")
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = None
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{what} {p} {_os_problem(exc)}") from None
    finally:
        if fd is not None:
            os.close(fd)
    if len(data) > max_bytes:
        raise error(f"{what} {p} is larger than the {max_bytes} bytes accepted")
    return data


def read_user_file(path, what: str = "file", *, max_bytes: int = MAX_INPUT_FILE_BYTES,
                   error: type[Exception] = InputError) -> str:
    """The UTF-8 text of a user's input file, refused before reading when it is not a regular
    file (a directory, /dev/zero, a FIFO, a socket, a symlink loop) or is larger than
    ``max_bytes``.

    The one reader of every file a user names: it never blocks on a FIFO and never reads
    more than ``max_bytes`` + 1 bytes."""
    data = read_user_bytes(path, what, max_bytes=max_bytes, error=error)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {Path(path)} is not UTF-8 text: {exc}") from None


_DTD = re.compile(r"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


def parse_xml(text, where: str = "XML", *, max_chars: int = MAX_INPUT_FILE_BYTES,
              error: type[Exception] = InputError) -> ET.Element:
    """The root element of XML ``text``; ``error`` naming ``where`` when it is not a string,
    is too long, declares a document type or entities, or is not well-formed."""
    if not isinstance(text, str):
        raise error(f"{where} must be XML text (a str), got {_shown(text)}")
    if len(text) > max_chars:
        raise error(f"{where} is {len(text)} characters, more than the {max_chars} accepted")
    if _DTD.search(text):
        raise error(f"{where} declares a document type or entities (<!DOCTYPE>/<!ENTITY>); "
                    "pineye reads plain XML only (no external or expanding entities)")
    try:
        return ET.fromstring(text)
    except ET.ParseError as exc:
        raise error(f"{where} is not well-formed XML: {exc}") from None
    except (ValueError, RecursionError) as exc:  # e.g. surrogates the parser cannot encode
        raise error(f"{where} cannot be parsed: {exc}") from None


__all__ = ["MAX_INPUT_FILE_BYTES", "user_path", "regular_file", "read_user_bytes",
           "read_user_file", "parse_xml"]
