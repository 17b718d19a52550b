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

**One transfer to the host.** :meth:`Program.on_host` returns the result as numpy arrays
read from the device in one transfer: the program itself concatenates its output leaves
into one float64 vector (booleans and integers are exact in float64 up to 2**53), and the
host cuts it back into the output pytree with the leaves' shapes and dtypes, recorded when
the program was traced. ``jax.device_get`` of a pytree reads each leaf apart (about 10 us a
leaf on a 2-core machine: 0.34 ms of a 33-leaf plan, more than a third of its program's
run time).
"""

from __future__ import annotations

import hashlib
import math
import os
import pickle
import tempfile
import threading
from functools import lru_cache, partial, wraps
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

#: where exported programs are kept (None: off; plain jit)
_DIRECTORY: list[Path | None] = [None]
SUFFIX = ".jaxexport"


#: XLA options of the programs a first command compiles (the plan program, the lateral
#: incomitance's own-position solve): LLVM at -O1 (``xla_backend_optimization_level``)
#: instead of XLA's default level. Measured on the plan program (2-core machine, alternating fresh
#: processes, 7 pairs): XLA compilation 10-25 % less CPU time (e.g. 9.90 / 10.01 / 10.15 s
#: -> 9.20 / 7.30 / 8.20 s), the cold start (import + first plan) 9.43 / 11.54 / 11.84 s ->
#: 9.06 / 9.26 / 9.96 s, the program's warm median about 5 % slower (0.52 -> 0.54 ms); -O0
#: compiles in 3.8 s but runs a plan in 1.5-2.6 ms. Batched programs keep XLA's default.
FIRST_USE_OPTIONS = {"xla_backend_optimization_level": 1}

#: the names of the programs whose Python body has been traced in this process
_TRACED: set[str] = set()
_TRACED_CHANGED = threading.Condition()


def wait_traced(name: str, timeout_s: float) -> bool:
    """Block until the program ``name`` has been traced in this process (its Python body
    run, or its exported form loaded: what follows, XLA's compilation, runs mostly without
    Python's interpreter lock), or ``timeout_s`` seconds have passed; True if it has. A
    thread that compiles other programs can start then without slowing that tracing."""
    with _TRACED_CHANGED:
        return _TRACED_CHANGED.wait_for(lambda: name in _TRACED, timeout=timeout_s)


def _note_traced(name: str) -> None:
    with _TRACED_CHANGED:
        _TRACED.add(name)
        _TRACED_CHANGED.notify_all()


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
                 eager_without_directory: bool = False, compiler_options: dict | None = None):
        self.name, self.static_argnames = name, tuple(static_argnames)
        self.compiler_options = dict(compiler_options or {})
        jit = partial(jax.jit, compiler_options=self.compiler_options or None)

        @wraps(fn)
        def noted(*args, **kwargs):  # the traced body, noted for wait_traced
            out = fn(*args, **kwargs)
            _note_traced(name)
            return out

        self.fn, self.raw = noted, fn  # raw: the body exported (_staged notes it, after)
        self.jitted = jit(noted, static_argnames=self.static_argnames)
        self.plain = fn if eager_without_directory else self.jitted
        self._loaded: dict[str, tuple] = {}
        # one jitted dispatcher per directory: jit's own cache maps each argument structure
        # to its loaded program, so a call costs what a plain jitted call costs
        self._dispatch = jit(self._staged, static_argnums=0,
                                 static_argnames=self.static_argnames)
        # the same two, returning the output leaves as one vector (on_host); the layout of
        # each argument structure's vector is recorded when it is traced
        self._layouts: dict[tuple, tuple] = {}
        self._jitted_packed = jit(self._packed, static_argnums=0,
                                      static_argnames=self.static_argnames)
        self._dispatch_packed = jit(self._staged_packed, static_argnums=(0, 1),
                                        static_argnames=self.static_argnames)

    def on_host(self, *args, **static):
        """The function's result as a pytree of numpy arrays, read from the device in one
        transfer (module docstring); the same values as ``jax.device_get(self(*args))``.
        Not for use under a transformation (its arguments must be concrete)."""
        leaves, in_tree = jax.tree.flatten(args)
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            raise TypeError(f"{self.name}.on_host needs concrete arguments (it reads the "
                            "result on the host); call the program itself under jit/vmap/grad")
        key = (tuple(sorted(static.items())), in_tree,
               tuple((x.shape, x.dtype) if hasattr(x, "dtype") else type(x) for x in leaves))
        folder = _DIRECTORY[0]
        if self.plain is not self.jitted and folder is None:
            return jax.device_get(self.plain(*args, **static))  # eager by choice
        flat = None
        if folder is not None:
            try:
                flat = self._dispatch_packed(str(folder), key, *args, **static)
            except Exception:  # speed only: the same program, traced
                flat = None
        if flat is None:
            flat = self._jitted_packed(key, *args, **static)
        return unpack(np.asarray(flat), self._layouts[key])

    def _packed(self, key, *args, **static):
        return pack(self._layouts, key, self.fn(*args, **static))

    def _staged_packed(self, folder: str, key, *args, **static):
        return pack(self._layouts, key, self._staged(folder, *args, **static))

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
        out = jax.tree.unflatten(out_tree, call(*leaves))
        _note_traced(self.name)  # exported (its serialisation is Python's too) or loaded
        return out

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
            out = self.raw(*jax.tree.unflatten(in_tree, xs), **static)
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


def pack(layouts: dict, key, out) -> jax.Array:
    """The leaves of the pytree ``out`` (traced) as one float64 vector; records
    ``layouts[key]`` = (tree, ((start, stop, shape, dtype), ...)) for :func:`unpack`."""
    leaves, tree = jax.tree.flatten(out)
    spans, start = [], 0
    for leaf in leaves:
        dtype = np.dtype(leaf.dtype)
        if dtype.kind not in "biuf" or dtype.itemsize > 8:
            raise TypeError(f"cannot pack a {dtype} output leaf into float64")
        stop = start + math.prod(leaf.shape)
        spans.append((start, stop, tuple(leaf.shape), dtype))
        start = stop
    layouts[key] = (tree, tuple(spans))
    if not leaves:
        return jnp.zeros(0)
    # lax.concatenate, and no conversion of a leaf already float64: jnp's promotion would
    # convert a weakly typed leaf (a traced Python float), which the loaded program does not
    # have, so the traced and the loaded program's modules would differ and the persistent
    # compilation cache miss the loaded one
    return jax.lax.concatenate([jnp.ravel(x) if x.dtype == jnp.float64
                                else jnp.ravel(x).astype(jnp.float64) for x in leaves], 0)


def unpack(flat: np.ndarray, layout: tuple):
    """The pytree :func:`pack` recorded ``layout`` for, cut from its vector ``flat``."""
    tree, spans = layout
    return jax.tree.unflatten(tree, [flat[a:b].reshape(shape).astype(dtype, copy=False)
                                     for a, b, shape, dtype in spans])


def program(fn, name: str, static_argnames: tuple[str, ...] = (),
            eager_without_directory: bool = False,
            compiler_options: dict | None = None) -> Program:
    """``fn`` jitted (``static_argnames`` static), exported to and loaded from the enabled
    directory (module docstring); ``eager_without_directory``: without a directory, call
    ``fn`` as it is (for functions run once per patient, where a compilation costs more
    than the eager run); ``compiler_options``: XLA options of this program's compilation
    (``jax.jit``'s; e.g. ``{"xla_backend_optimization_level": 1}``)."""
    return Program(fn, name, static_argnames, eager_without_directory, compiler_options)
