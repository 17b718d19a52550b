"""Shared fixtures: one loaded patient and its healthy activations for the whole session, so
that the jitted functions compile once (patients are pytrees of fixed shapes)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI keeps a persistent compilation cache in ~/.cache; tests must not write there.
os.environ["PINEYE_NO_COMPILE_CACHE"] = "1"
# One compilation cache for the whole run instead, in a temporary directory made by the
# first pytest process and inherited by everything it starts: the workers of a parallel run
# (pytest -n), the notebook kernels and the command-line subprocesses. A program one of
# them compiled (the plan program: tens of seconds on a small machine) is then read by the
# others, not compiled again. JAX reads these variables when it is imported; only programs
# whose compilation took longer than the threshold are written.
if "PINEYE_TEST_COMPILE_CACHE" not in os.environ:
    import tempfile

    os.environ["PINEYE_TEST_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="pineye-test-jax-")
    os.environ["PINEYE_TEST_COMPILE_CACHE_OWNER"] = str(os.getpid())
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["PINEYE_TEST_COMPILE_CACHE"]
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
# The suite compiles a few hundred programs and runs most of them a few times: it compiles
# them without LLVM's optimisation passes (XLA's backend level 0; the command line and the
# benchmarks keep XLA's default). The same operations in the same order, so the same numbers
# to round-off (benchmarks/regression.py agrees at both levels); measured on
# tests/test_web_routes.py, the longest file: 184 s of CPU instead of 284 s. A caller's own
# level in XLA_FLAGS is kept, e.g. XLA_FLAGS=--xla_backend_optimization_level=2 to run the
# suite as the command line compiles.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join(
        f for f in (os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0") if f)

from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run, so CI cannot pass or fail by chance;
# PINEYE_HYPOTHESIS_RANDOM=1 explores new examples locally.
settings.register_profile("deterministic", derandomize=True, database=None)
if not os.environ.get("PINEYE_HYPOTHESIS_RANDOM"):
    settings.load_profile("deterministic")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import pineye.model  # noqa: E402,F401  (switches JAX to float64 before any array exists)
from pineye.solvers.activation import activations_holding_gaze  # noqa: E402
from pineye.model.patient import load_patient  # noqa: E402
from pineye.model.rotations import exp_so3  # noqa: E402


def pytest_unconfigure(config):
    # the process that made the run's compilation cache removes it
    if os.environ.get("PINEYE_TEST_COMPILE_CACHE_OWNER") == str(os.getpid()):
        import shutil

        shutil.rmtree(os.environ["PINEYE_TEST_COMPILE_CACHE"], ignore_errors=True)


# The longest files (the longest first, as a parallel run measured them), started first: a
# parallel run hands out whole files in collection order (--dist loadfile), so a long file
# collected last would run alone while the other workers wait at the end.
LONGEST_FILES = ("test_web_routes.py", "test_field_of_gaze.py", "test_notebooks.py",
                 "test_fuzz.py", "test_uncertainty.py", "test_opensim_default_plant.py",
                 "test_opensim_oracle.py", "test_batch.py", "test_studies.py", "test_cli.py",
                 "test_paths.py", "test_planning.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files keep
    # their own order, the other files theirs


def pytest_configure(config):
    # A test that must stay long (a whole study, a fresh process) says so; CI runs it, a
    # local run may leave it out with -m "not slow". Nothing is skipped by default.
    config.addinivalue_line("markers", "slow: a test that must stay long (runs in CI; "
                            "deselect locally with -m 'not slow')")


@pytest.fixture(scope="session")
def patient_model():
    return load_patient()


@pytest.fixture(scope="session")
def patient(patient_model):
    return patient_model.patient


@pytest.fixture(scope="session")
def healthy_activations(patient):
    return jnp.asarray(activations_holding_gaze(jnp.eye(3), patient).activations)


def random_rotations(n, max_angle_rad=0.5, seed=0):
    """n rotations with random axes and angles up to max_angle_rad."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        out.append(exp_so3(jnp.asarray(axis * rng.uniform(0, max_angle_rad))))
    return out
