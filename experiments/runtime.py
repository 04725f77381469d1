"""Starting JAX and compiling: the one place where float64, the persistent compilation
cache, the XLA loop flag and the number of host devices are set, before JAX starts.

- :func:`start_jax`: configure and import JAX (call it before anything imports JAX);
  :func:`cache_dir`: the persistent cache's folder;
- :func:`compiling`: prints ``compiling <what> ... (N s)``; :func:`compiled_run`
  compiles ahead of time (kept per key for the process; :func:`forget_compiled` drops
  them) and times the run; :func:`progress`: a tqdm bar.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time

__all__ = ["start_jax", "cache_dir", "compiling", "compiled_run", "forget_compiled",
           "progress", "FAST_LOOPS_MIN_JAXLIB"]


_FAST_LOOPS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"


def cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "soro_spt", "jax")


#: The jaxlib versions on which the small-loop option was measured to help
#: (benchmarks/bench_dynamics.py; docs/performance.md, "Loops as one kernel").
FAST_LOOPS_MIN_JAXLIB = (0, 10)


def _fast_loops_supported() -> bool:
    from importlib import metadata

    try:
        version = tuple(int(p) for p in metadata.version("jaxlib").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    return version >= FAST_LOOPS_MIN_JAXLIB


def start_jax(args=None, *, host_devices: int | None = None, fast_loops: bool = False):
    """Configure and import JAX (call before anything imports it); returns ``jax``.

    float64 on; the persistent compilation cache unless ``args.no_cache`` (a folder
    that cannot be written gives a warning and no cache); ``host_devices`` CPU devices
    (e.g. ``os.cpu_count()`` for sweeps); the XLA:CPU small-loop flag (a loop without
    custom calls compiled into one kernel; docs/performance.md) when ``fast_loops`` or
    ``args.fast_loops``, on a jaxlib where it was measured (otherwise a warning says it
    was not set).

    With the cache on, ``EQX_ON_ERROR`` defaults to ``nan``: equinox's run-time checks
    (``error_if``: ``soro_spt.equilibrium(..., throw=True)`` and ``simulate(...,
    throw=True)`` inside a transformation, some of diffrax's argument checks) then return
    NaN instead of calling back into Python, and an executable with a host callback
    cannot be cached. A check that fires makes the result non-finite, which
    ``Solution.status`` reports. (The closed loop itself has no such check.)

    When JAX is already imported (a test or a notebook calling an entry point's
    ``main``), the XLA flags can no longer take effect and are left as they are;
    float64 and the cache are still switched on (a cache folder the process has set
    already is kept).
    """
    if "jax" in sys.modules:
        return _configure(sys.modules["jax"], args)
    flags = os.environ.get("XLA_FLAGS", "")
    if host_devices and host_devices > 1 and "device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={int(host_devices)}"
    if (fast_loops or getattr(args, "fast_loops", False)) and "small_while_loop" not in flags:
        if _fast_loops_supported():
            flags += " " + _FAST_LOOPS
        else:
            print(f"warning: XLA's small-loop option not set: it was measured on jaxlib >= "
                  f"{'.'.join(map(str, FAST_LOOPS_MIN_JAXLIB))} only", file=sys.stderr)
    if flags.strip():
        os.environ["XLA_FLAGS"] = flags.strip()
    if not getattr(args, "no_cache", False) and "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    import jax

    return _configure(jax, args)


def _configure(jax, args):
    jax.config.update("jax_enable_x64", True)
    # A cache the process has already (a test session, a notebook) stays: moving it would
    # change every later program's cache key (the folder is part of it).
    if not getattr(args, "no_cache", False) and not jax.config.jax_compilation_cache_dir:
        d = cache_dir()
        try:
            os.makedirs(d, exist_ok=True)
            with tempfile.TemporaryFile(dir=d):
                pass
        except OSError as err:
            print(f"warning: compilation cache {d!r} is not writable ({err.strerror or err}); "
                  f"running without it", file=sys.stderr)
        else:
            jax.config.update("jax_compilation_cache_dir", d)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return jax


@contextlib.contextmanager
def compiling(what: str):
    """``compiling <what> ...`` then its duration (compilation or cache load)."""
    print(f"compiling {what} ...", end="", flush=True)
    t0 = time.perf_counter()
    try:
        yield
    except BaseException:
        print(" stopped", flush=True)  # end the line: an error message follows on its own
        raise
    print(f" ({time.perf_counter() - t0:.1f} s)", flush=True)


_COMPILED = {}


def forget_compiled() -> None:
    """Drop the executables :func:`compiled_run` keeps for this process (e.g. to free
    memory between test files; JAX's own caches: ``jax.clear_caches()``)."""
    _COMPILED.clear()


def compiled_run(fn, *args, repeat: int = 1, key=None, what: str | None = None):
    """Compile ``eqx.filter_jit(fn)`` for ``args`` ahead of time, then run it ``repeat`` times.

    Returns ``(result, compile_time, run_time)`` in seconds: the run time is the median
    over the repeats, results blocked on. ``what``: print ``compiling <what> ... (N s)``.
    With a hashable ``key`` (naming ``fn`` and its static settings) the executable is
    kept for this process and reused for arguments of the same structure and shapes
    (``compile_time`` is then 0).
    """
    import statistics

    import equinox as eqx
    import jax

    compiled = None
    if key is not None:
        leaves, treedef = jax.tree_util.tree_flatten(eqx.filter(args, eqx.is_array))
        key = (key, treedef, tuple((x.shape, x.dtype) for x in leaves))
        compiled = _COMPILED.get(key)
    compile_time = 0.0
    if compiled is None:
        t0 = time.perf_counter()
        with compiling(what) if what else contextlib.nullcontext():
            compiled = eqx.filter_jit(fn).lower(*args).compile()
        if key is not None:
            _COMPILED[key] = compiled
        compile_time = time.perf_counter() - t0
    times = []
    for _ in range(max(1, int(repeat))):
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t1)
    return out, compile_time, statistics.median(times)


def progress(total: int, desc: str, unit: str = "it", disable: bool = False):
    """A tqdm bar on stderr for a loop the user waits on (``disable``: none)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True)
