"""Compiled programs kept across processes as exported StableHLO: a fresh command skips tracing.

JAX's persistent compilation cache (:mod:`pineye.cli.compile_cache`) keeps the XLA
executables, but a fresh process still traces and lowers every jitted function to find them
(for the plan program alone about 2 s of Python on a 2-core machine). :func:`program` wraps a
pure function whose arguments are a pytree of arrays (and static keywords): once a
directory is enabled (:func:`enable`; the ``pineye`` command line does it beside the
compilation cache), the first call for an argument structure exports the jitted function
(``jax.export``: its StableHLO with the input and output pytree structures) into that
directory, and later processes load it instead of tracing, then compile it (a hit of the
compilation cache). Without a directory, and whenever export or loading fails, the function
is simply jitted: the results are the same program's either way.

Each file is keyed by the program's name, the static keywords, the argument structure
(pytree definition, shapes, dtypes), jax's version and x64 setting, and a fingerprint of the
installed pineye package (its Python sources and data files): changed code never loads an
old program. The files are opaque; delete them at any time.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from functools import lru_cache
from pathlib import Path

import jax

#: where exported programs are kept (None: off; plain jit)
_DIRECTORY: list[Path | None] = [None]
SUFFIX = ".jaxexport"


def enable(directory: str | os.PathLike) -> Path:
    """Keep exported programs in ``directory`` (created). Returns it."""
    path = Path(directory).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    _DIRECTORY[0] = path
    return path


def disable() -> None:
    _DIRECTORY[0] = None


def directory() -> Path | None:
    return _DIRECTORY[0]


@lru_cache(maxsize=1)
def package_fingerprint() -> str:
    """sha256 over pineye's Python sources and data files (names and bytes)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.suffix in (".py", ".csv", ".json", ".urdf", ".osim") \
                and "__pycache__" not in p.parts:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


class Program:
    """A jitted function that, with a directory enabled, is exported once per argument
    structure and loaded by later processes (module docstring). Call it as the function."""

    def __init__(self, fn, name: str, static_argnames: tuple[str, ...] = (),
                 eager_without_directory: bool = False):
        self.fn, self.name, self.static_argnames = fn, name, tuple(static_argnames)
        self.jitted = jax.jit(fn, static_argnames=self.static_argnames)
        self.plain = fn if eager_without_directory else self.jitted
        self._loaded: dict[str, tuple] = {}
        # one jitted dispatcher per directory: jit's own cache maps each argument structure
        # to its loaded program, so a call costs what a plain jitted call costs
        self._dispatch = jax.jit(self._staged, static_argnums=0,
                                 static_argnames=self.static_argnames)

    def __call__(self, *args, **static):
        folder = _DIRECTORY[0]
        if folder is None or set(static) - set(self.static_argnames):
            return self.plain(*args, **static)
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args)):
            return self.jitted(*args, **static)  # inside jit / vmap / grad
        try:
            return self._dispatch(str(folder), *args, **static)
        except Exception:  # speed only: the same program, traced
            return self.jitted(*args, **static)

    def _staged(self, folder: str, *args, **static):
        """Traced once per argument structure (by :attr:`_dispatch`): the exported program
        for it, loaded or exported, called on the arguments."""
        leaves, in_tree = jax.tree.flatten(args)
        structs = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
        key = self._key(in_tree, structs, static)
        call, out_tree = self._loaded.get(key) or self._load(Path(folder), key) \
            or self._export(Path(folder), key, in_tree, structs, static)
        return jax.tree.unflatten(out_tree, call(*leaves))

    def _key(self, in_tree, leaves, static) -> str:
        h = hashlib.sha256()
        for part in (self.name, repr(sorted(static.items())), repr(in_tree),
                     repr([(x.shape, str(x.dtype)) for x in leaves]), jax.__version__,
                     repr(jax.config.jax_enable_x64), package_fingerprint()):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest()[:32]

    def _path(self, folder: Path, key: str) -> Path:
        return folder / f"{self.name}-{key}{SUFFIX}"

    def _load(self, folder: Path, key: str):
        path = self._path(folder, key)
        if not path.is_file():
            return None
        with open(path, "rb") as f:
            blob, out_tree = pickle.load(f)
        entry = (jax.export.deserialize(bytearray(blob)).call, out_tree)
        self._loaded[key] = entry
        return entry

    def _export(self, folder: Path, key: str, in_tree, leaves, static):
        box = {}

        def flat(*xs):
            out = self.fn(*jax.tree.unflatten(in_tree, xs), **static)
            ys, box["tree"] = jax.tree.flatten(out)
            return ys

        exp = jax.export.export(jax.jit(flat))(*leaves)
        blob = bytes(exp.serialize())
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".export-")
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump((blob, box["tree"]), f)
            os.replace(tmp, self._path(folder, key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        entry = (exp.call, box["tree"])
        self._loaded[key] = entry
        return entry


def program(fn, name: str, static_argnames: tuple[str, ...] = (),
            eager_without_directory: bool = False) -> Program:
    """``fn`` jitted (``static_argnames`` static), exported to and loaded from the enabled
    directory (module docstring); ``eager_without_directory``: without a directory, call
    ``fn`` as it is (for functions run once per patient, where a compilation costs more
    than the eager run)."""
    return Program(fn, name, static_argnames, eager_without_directory)
