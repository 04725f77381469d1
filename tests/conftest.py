import gc
import os
import sys
from importlib import metadata

import pytest

# XLA:CPU's element-wise fusion emitters instead of its MLIR-based ones: the suite is
# almost all compilation, and they compile its programs faster (docs/performance.md,
# "Test suite"); results agree to round-off. Set before JAX's CPU backend starts, and
# only on the jaxlib series where it was measured (an XLA flag that a jaxlib does not
# know aborts the process). SORO_SPT_TEST_EMITTERS=default keeps XLA's default.
LEGACY_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
LEGACY_EMITTERS_JAXLIB = ((0, 10),)


def _jaxlib_series():
    try:
        return tuple(int(p) for p in metadata.version("jaxlib").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return None


_flags = os.environ.get("XLA_FLAGS", "")
if (os.environ.get("SORO_SPT_TEST_EMITTERS", "legacy") != "default"
        and "fusion_emitters" not in _flags and _jaxlib_series() in LEGACY_EMITTERS_JAXLIB):
    os.environ["XLA_FLAGS"] = (_flags + " " + LEGACY_EMITTERS).strip()

import jax  # noqa: E402

# float64 in every test (the model's tolerances are round-off level).
jax.config.update("jax_enable_x64", True)

# Compiled programs are shared across test processes and runs through JAX's
# persistent cache (most of the suite's time is compilation). SORO_SPT_TEST_CACHE=0
# turns it off; the folder is the user's cache folder, never the repository.
if os.environ.get("SORO_SPT_TEST_CACHE", "1") != "0":
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "soro_spt", "jax-tests")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        folder = None
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


#: The files whose tests take longest (mostly compilation), heaviest first (measured one
#: file at a time from a warm persistent cache: test_gradients.py 730 s, the next 238 s).
#: pytest-xdist's ``--dist loadfile`` hands whole files to the workers in collection
#: order (with its reordering by test count turned off, below), so running these first
#: keeps one worker from finishing a long file alone at the end.
HEAVY_FIRST = ("test_gradients.py", "test_noise_delay.py", "test_rates.py", "test_actuation.py",
               "test_closed_loop_gradients.py", "test_controllers.py", "test_simulate.py",
               "test_statics.py", "test_articulated.py", "test_realism.py", "test_experiments.py",
               "test_analysis.py", "test_integrate.py", "test_stiff.py", "test_fast_path.py",
               "test_tune.py", "test_sweep.py", "test_scheduled.py", "test_control.py",
               "test_closed_loop_sweeps.py", "test_transforms.py", "test_lie.py",
               "test_reference_tendon.py")


def pytest_configure(config):
    # pytest-xdist >= 3.7 hands out files with the most tests first; this suite's time is
    # in a few files of few long tests, so keep the collection order above.
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))


#: A test worker lets its compiled programs go after a test file when its resident memory
#: is above this (bytes): a worker runs many files in one process, and JAX's in-memory
#: caches keep every program it compiled and traced (a worker of two grew to 19.6 GB and
#: was killed for memory on this 24 GB machine kind). Below it, later files reuse the
#: programs (re-tracing one is most of its cost where the persistent cache has it:
#: clearing after every file doubled the suite's time). SORO_SPT_TEST_MEMORY_GB sets it.
RELEASE_ABOVE = float(os.environ.get("SORO_SPT_TEST_MEMORY_GB", "4")) * 2**30


def _resident_bytes():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None  # not Linux: never released


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    yield
    rss = _resident_bytes()
    if rss is None or rss < RELEASE_ABOVE:
        return
    jax.clear_caches()
    runtime = sys.modules.get("experiments.runtime")  # the programs' own compiled runs
    if runtime is not None:
        runtime.forget_compiled()
    gc.collect()
