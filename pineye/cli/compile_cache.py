"""Persistent JAX compilation cache: a second process starts in seconds, not ~10 s.

A fresh process spends most of its first plan compiling the jitted steps with XLA (see
benchmarks/README.md). JAX can keep the compiled programs on disk and reuse them in later
processes whose programs are identical (same code, shapes, jax/jaxlib and machine), which
removes the XLA compilation from every process after the first; tracing and lowering
remain.

The ``pineye`` command line turns it on (a surgeon's second command should not wait for the
compiler again); set ``PINEYE_NO_COMPILE_CACHE=1`` to keep it off. The library never turns
it on by itself and the tests keep it off; from Python:

    import pineye.compile_cache
    pineye.compile_cache.enable()          # before the first plan; default directory below

or, without code, JAX's own environment variables (the same settings)::

    JAX_COMPILATION_CACHE_DIR=~/.cache/pineye/jax \\
    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0 \\
    JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES=0  pineye plan --deviation 25 --exo

The two thresholds are set to 0 because pineye's programs are small (the default keeps only
programs that took over 1 s to compile, which leaves a cold start of many sub-second
compilations). The cache is a directory of opaque files (about 1 MB for the planning
steps); delete it at any time.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_DIRECTORY = "PINEYE_JAX_CACHE_DIR"
ENV_DISABLE = "PINEYE_NO_COMPILE_CACHE"


def default_directory() -> Path:
    """$PINEYE_JAX_CACHE_DIR, else $XDG_CACHE_HOME/pineye/jax, else ~/.cache/pineye/jax."""
    if os.environ.get(ENV_DIRECTORY):
        return Path(os.environ[ENV_DIRECTORY]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "pineye" / "jax"


def enable(directory: str | os.PathLike | None = None) -> Path:
    """Keep compiled programs in ``directory`` (created) and reuse them across processes.

    Call it before the first jitted call of the process (compilations made earlier are not
    written). Returns the directory."""
    import jax

    path = Path(directory).expanduser() if directory is not None else default_directory()
    path.mkdir(parents=True, exist_ok=True)
    if not os.access(path, os.W_OK):
        raise OSError(f"the compilation cache directory {path} is not writable")
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from .. import exported

    exported.enable(path.with_name(path.name + "-exported"))  # the traced programs too
    return path


def is_empty(directory: Path) -> bool:
    """True when ``directory`` holds no compiled program yet (missing or empty)."""
    try:
        return not any(Path(directory).iterdir())
    except OSError:
        return True


FILLING_MESSAGE = ("pineye: first run on this machine: compiling the model's programs and "
                   "keeping them in {path} (later commands start in seconds)")


def enable_for_command_line(announce=None) -> Path | None:
    """What ``pineye`` does at start: enable the cache unless $PINEYE_NO_COMPILE_CACHE is set.
    A cache that cannot be created only costs speed, so it is then left off (None).

    When the cache is empty, ``announce`` (default: a line on standard error) is called with
    :data:`FILLING_MESSAGE`: this command fills it and takes longer than the later ones."""
    if os.environ.get(ENV_DISABLE, "").strip() not in ("", "0"):
        return None
    path = default_directory()
    empty = is_empty(path)
    try:
        path = enable(path)
    except OSError:
        return None
    if empty:
        if announce is None:
            import sys

            def announce(message):
                print(message, file=sys.stderr, flush=True)
        announce(FILLING_MESSAGE.format(path=path))
    return path
