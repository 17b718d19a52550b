"""The command line's persistent compilation cache: on by default, off with
PINEYE_NO_COMPILE_CACHE, and announced when this command is the one that fills it."""

from pineye.cli import compile_cache


def _fake_enable(path):  # the real one switches JAX's cache on for the whole test session
    path.mkdir(parents=True, exist_ok=True)
    return path


def test_the_first_command_says_it_fills_the_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(compile_cache.ENV_DIRECTORY, str(cache))
    monkeypatch.delenv(compile_cache.ENV_DISABLE, raising=False)
    monkeypatch.setattr(compile_cache, "enable", _fake_enable)
    said = []
    assert compile_cache.enable_for_command_line(said.append) == cache
    assert len(said) == 1 and "first run" in said[0] and str(cache) in said[0]
    (cache / "program").write_bytes(b"x")  # a later command finds the cache filled
    said.clear()
    assert compile_cache.enable_for_command_line(said.append) == cache
    assert said == []


def test_the_cache_can_be_switched_off(tmp_path, monkeypatch):
    monkeypatch.setenv(compile_cache.ENV_DIRECTORY, str(tmp_path / "c"))
    monkeypatch.setenv(compile_cache.ENV_DISABLE, "1")
    said = []
    assert compile_cache.enable_for_command_line(said.append) is None
    assert said == [] and not (tmp_path / "c").exists()
