"""pineye.exported: a program exported once and loaded by a later process gives the jitted
function's results; without a directory it is the jitted function; a changed package or a
new argument structure exports anew."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pineye import exported


def _f(x, p, *, scale):
    return {"y": jnp.sin(x) * p["a"] * scale, "n": jnp.sum(x)}


@pytest.fixture
def folder(tmp_path):
    yield exported.enable(tmp_path / "exported")
    exported.disable()


def test_export_then_load_gives_the_jitted_results(folder):
    x, p = jnp.linspace(0.0, 1.0, 5), {"a": jnp.asarray(2.0)}
    want = jax.jit(_f, static_argnames="scale")(x, p, scale=3.0)
    first = exported.program(_f, "f", static_argnames=("scale",))
    got = first(x, p, scale=3.0)  # exports
    files = sorted(folder.glob("f-*" + exported.SUFFIX))
    assert len(files) == 1
    later = exported.program(_f, "f", static_argnames=("scale",))  # a new process's object
    again = later(x, p, scale=3.0)  # loads the file, traces nothing of _f
    for out in (got, again):
        np.testing.assert_allclose(out["y"], want["y"], rtol=0, atol=0)
        assert float(out["n"]) == float(want["n"])
    later(x, p, scale=4.0)  # another static value: another program
    later(jnp.zeros(7), p, scale=3.0)  # another shape: another program
    assert len(list(folder.glob("f-*" + exported.SUFFIX))) == 3


def test_a_changed_package_does_not_load_an_old_program(folder, monkeypatch):
    x, p = jnp.ones(3), {"a": jnp.asarray(1.0)}
    exported.program(_f, "g", static_argnames=("scale",))(x, p, scale=1.0)
    monkeypatch.setattr(exported, "package_fingerprint", lambda: "another version")
    exported.program(_f, "g", static_argnames=("scale",))(x, p, scale=1.0)
    assert len(list(folder.glob("g-*" + exported.SUFFIX))) == 2


def test_without_a_directory_and_under_a_transformation_it_is_the_function(tmp_path):
    exported.disable()
    prog = exported.program(_f, "h", static_argnames=("scale",))
    x, p = jnp.ones(3), {"a": jnp.asarray(2.0)}
    np.testing.assert_allclose(prog(x, p, scale=1.0)["y"], 2.0 * np.sin(1.0))
    exported.enable(tmp_path / "e")
    try:
        grad = jax.grad(lambda a: prog(x, {"a": a}, scale=1.0)["y"].sum())(jnp.asarray(2.0))
        assert float(grad) == pytest.approx(3 * np.sin(1.0))  # traced: the jitted function
        assert not list((tmp_path / "e").glob("*"))
    finally:
        exported.disable()


def test_an_unreadable_file_falls_back_to_the_jitted_function(folder):
    x, p = jnp.ones(2), {"a": jnp.asarray(1.0)}
    prog = exported.program(_f, "k", static_argnames=("scale",))
    prog(x, p, scale=1.0)
    (path,) = folder.glob("k-*" + exported.SUFFIX)
    path.write_bytes(b"not a program")
    out = exported.program(_f, "k", static_argnames=("scale",))(x, p, scale=1.0)
    np.testing.assert_allclose(out["y"], np.sin(1.0))


def _mixed(x, p, *, scale):
    return {"y": jnp.sin(x) * p["a"] * scale, "n": jnp.sum(x > 0.5).astype(jnp.int32),
            "ok": jnp.all(x >= 0.0), "m": jnp.outer(x, x)}


@pytest.mark.parametrize("with_directory", [False, True])
def test_on_host_reads_the_same_pytree_in_one_transfer(tmp_path, with_directory):
    exported.disable()
    if with_directory:
        exported.enable(tmp_path / "e")
    try:
        x, p = jnp.linspace(0.0, 1.0, 5), {"a": jnp.asarray(2.0)}
        want = jax.device_get(jax.jit(_mixed, static_argnames="scale")(x, p, scale=3.0))
        for prog in (exported.program(_mixed, "mixed", static_argnames=("scale",)),
                     exported.program(_mixed, "mixed", static_argnames=("scale",))):
            for _ in range(2):  # traced, then from jit's cache: the layout recorded once
                got = prog.on_host(x, p, scale=3.0)
                assert set(got) == set(want)
                for k in want:
                    assert isinstance(got[k], np.ndarray) and got[k].dtype == want[k].dtype
                    assert got[k].shape == np.shape(want[k])
                    np.testing.assert_array_equal(got[k], want[k])
        # another structure: its own layout
        got = prog.on_host(jnp.ones(3), p, scale=1.0)
        assert got["m"].shape == (3, 3) and int(got["n"]) == 3 and bool(got["ok"])
        with pytest.raises(TypeError, match="concrete"):
            jax.jit(lambda a: prog.on_host(x, {"a": a}, scale=1.0)["y"])(jnp.asarray(1.0))
    finally:
        exported.disable()
    if with_directory:
        assert list((tmp_path / "e").glob("mixed-*" + exported.SUFFIX))


def _weak(x):
    return {"y": jnp.sin(x), "one": jnp.asarray(1.0)}  # "one": a weakly typed leaf


def test_on_host_traces_the_same_module_exporting_and_loading(folder):
    """The persistent compilation cache keys on the module: the process that exports a
    program and the one that loads it must pack its leaves into the same module (a weakly
    typed leaf converted in one and not the other made every first cached command compile
    again)."""
    x = jnp.linspace(0.0, 1.0, 4)
    texts = []
    for _ in range(2):  # the first exports, the second (a new process's object) loads
        prog = exported.program(_weak, "weak")
        np.testing.assert_allclose(prog.on_host(x)["y"], np.sin(x))
        leaves, tree = jax.tree.flatten((x,))
        key = ((), tree, tuple((v.shape, v.dtype) for v in leaves))
        texts.append(prog._dispatch_packed.lower(str(folder), key, x).as_text())
    assert texts[0] == texts[1]


@pytest.mark.parametrize("with_directory", [False, True])
def test_wait_traced_says_when_a_program_has_been_traced(tmp_path, with_directory):
    """A thread that compiles other programs waits for this one's tracing (pineye.exported
    .wait_traced): False until the program was traced (exported, with a directory), True
    from then on, the same for on_host."""
    if with_directory:
        exported.enable(tmp_path / "exported")
    try:
        name = f"traced-{with_directory}"
        f = exported.program(_f, name, static_argnames=("scale",))
        assert not exported.wait_traced(name, timeout_s=0.01)
        f.on_host(jnp.zeros(3), {"a": jnp.asarray(1.0)}, scale=1.0)
        assert exported.wait_traced(name, timeout_s=0.0)
        assert not exported.wait_traced(name + "-other", timeout_s=0.0)
    finally:
        exported.disable()


@pytest.mark.parametrize("with_directory", [False, True])
def test_compiler_options_give_the_same_program_results(tmp_path, with_directory):
    """A program compiled with its own XLA options (the plan program's -O1:
    exported.FIRST_USE_OPTIONS) gives the plain jitted function's results, exported or not."""
    if with_directory:
        exported.enable(tmp_path / "exported")
    try:
        x, p = jnp.linspace(0.0, 1.0, 5), {"a": jnp.asarray(2.0)}
        want = jax.jit(_f, static_argnames="scale")(x, p, scale=3.0)
        f = exported.program(_f, f"f-options-{with_directory}", static_argnames=("scale",),
                             compiler_options=exported.FIRST_USE_OPTIONS)
        for got in (f(x, p, scale=3.0), f.on_host(x, p, scale=3.0)):
            np.testing.assert_allclose(got["y"], want["y"], rtol=1e-15, atol=0)
    finally:
        exported.disable()
