"""The one command line of every experiment and benchmark.

- :func:`parser`: ``--quick``, ``--json``, ``--out``, ``--no-figures``, ``--no-cache``,
  ``--fast-loops``; ``--help`` imports no JAX; a bad value is one line
  ``error: ...`` and exit status 2.
- :func:`main`: runs an entry point; a ``ValueError``/``TypeError`` raised by the
  library on user input, or a failed output check, becomes one line ``error: ...``
  and exit 2 (``SORO_SPT_TRACEBACK=1`` shows the traceback instead).
- :func:`start_jax`: the one place where float64, the persistent compilation cache,
  the XLA loop flag and the number of host devices are set, before JAX starts.
- :func:`check_writable`: output folders are checked before anything is computed.
- :func:`compiling`: prints ``compiling <what> ... (N s)``; :func:`compiled_run`
  compiles ahead of time and times the run; :func:`progress`: a tqdm bar.
- argument types and checks: :func:`positive`, :func:`positive_int`, :func:`finite`,
  :func:`fraction`, :func:`key_values` (``KEY=VALUE`` options), :func:`gain_values`, :func:`check_schedule`,
  :func:`check_fast`.
- the digital loop's options: :func:`add_digital` (``--noise``, ``--noise-seed``,
  ``--delay``, ``--u-max``), :func:`check_digital` (before JAX starts),
  :func:`digital_kwargs` (``soro_spt.simulate``'s ``noise=``, ``delay=``, ``u_max=``),
  :func:`digital_config` (their record for the JSON), :func:`measurement_noise`.
- :func:`fmt`, :func:`table`: 3 significant digits, aligned columns.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time

__all__ = ["parser", "main", "start_jax", "check_writable", "compiling", "fmt", "table",
           "CliError", "positive", "positive_int", "nonnegative_int", "finite", "fraction",
           "key_values", "check_schedule", "check_fast", "compiled_run", "progress",
           "add_digital", "check_digital", "digital_kwargs", "digital_config",
           "measurement_noise", "CONTROLLER_NAMES", "forget_compiled", "gain_values"]


#: The registered controllers' names (``soro_spt.control.registry.names()``), spelled
#: here because a parser runs before JAX may be imported (:func:`start_jax` sets what
#: must be set first); tests/test_cli.py checks that the two agree.
CONTROLLER_NAMES = ("spt", "pd", "ct", "robust")


class CliError(Exception):
    """A bad command-line value found after parsing (shown as one line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message)
        sys.stderr.write(f"error: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def parser(prog: str, doc: str, *, quick: str = "small configuration",
           fast_loops: bool = False) -> argparse.ArgumentParser:
    """The shared parser. ``quick`` says what ``--quick`` runs and what it costs;
    ``fast_loops``: the XLA small-loop flag on by default (``--no-fast-loops`` opts out),
    for a program whose runs are long against its compilation."""
    ap = _Parser(prog=f"python -m {prog}", description=doc,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help=quick)
    ap.add_argument("--json", default=None, metavar="PATH", help="write all numbers here")
    ap.add_argument("--out", default=f"out/{prog.split('.')[-1]}", metavar="DIR",
                    help="folder for figures and tables (default %(default)s)")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    ap.add_argument("--no-cache", action="store_true",
                    help="do not use the persistent compilation cache "
                         "(default: $XDG_CACHE_HOME/soro_spt/jax, else ~/.cache/soro_spt/jax)")
    ap.add_argument("--fast-loops", action=argparse.BooleanOptionalAction, default=fast_loops,
                    help="ask XLA:CPU to compile loops without custom calls into one kernel: "
                         "PD and open-loop runs about 3x faster, compilation up to 3x longer "
                         "(docs/performance.md, 'Loops as one kernel'; default "
                         f"{'on' if fast_loops else 'off'})")
    return ap


# ---------------------------------------------------------------- argument types

def _number(text: str, convert, ok, expected: str):
    try:
        v = convert(text)
    except ValueError:
        v = None
    if v is None or not ok(v):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return v


def positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a number > 0")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _number(text, int, lambda v: v >= 1, "an integer >= 1")


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _number(text, int, lambda v: v >= 0, "an integer >= 0")


def finite(text: str) -> float:
    """argparse type: a finite number (``nan`` and ``inf`` are refused)."""
    return _number(text, float, math.isfinite, "a finite number")


def fraction(text: str) -> float:
    """argparse type: a number in (0, 1)."""
    return _number(text, float, lambda v: 0 < v < 1, "a number in (0, 1)")


def gain_values(items, option: str = "--gain") -> dict:
    """``["KEY=VALUE", ...]`` to ``{KEY: float, or the text of a design choice}`` (e.g.
    ``omega=4``, ``feedforward_rate=slow``); the controller checks them
    (``soro_spt.control.registry.check_gains``). Repeated keys are refused."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise CliError(f"{option}: expected KEY=VALUE, got {item!r}")
        if key in out:
            raise CliError(f"{option}: {key!r} given twice")
        try:
            out[key] = float(value)
        except ValueError:  # a design choice by name
            out[key] = value.strip()
    return out


def key_values(items, option: str = "--model", allowed=None) -> dict:
    """``["KEY=VALUE", ...]`` to ``{KEY: float or tuple of floats}``.

    ``VALUE`` is a number or a comma-separated vector (``tip_force=0,9,0``); every
    entry must be finite. ``allowed``: the valid keys (``CliError`` naming them for
    any other). Repeated keys are refused.
    """
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise CliError(f"{option} takes KEY=VALUE (a number or a comma-separated vector, "
                           f"e.g. young=100e3 or tip_force=0,9,0), got {item!r}")
        if allowed is not None and key not in allowed:
            raise CliError(f"{option}: unknown key {key!r} (one of {', '.join(sorted(allowed))})")
        if key in out:
            raise CliError(f"{option}: {key!r} given twice")
        try:
            numbers = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise CliError(f"{option} {key}: expected a number or comma-separated numbers, "
                           f"got {value!r}") from None
        if not all(math.isfinite(v) for v in numbers):
            raise CliError(f"{option} {key}: values must be finite, got {value!r}")
        out[key] = numbers[0] if len(numbers) == 1 else numbers
    return out


def check_schedule(t1: float, h_fast: float, slow_every: int) -> None:
    """``CliError`` unless the horizon ``t1`` is a whole number of slow periods
    ``slow_every * h_fast`` (what :func:`soro_spt.simulate` requires)."""
    h_slow = h_fast * slow_every
    r = t1 / h_slow
    if round(r) < 1 or abs(r - round(r)) > 1e-9 * max(1.0, r):
        raise CliError(f"--t1 = {t1:g} s must be a whole number of slow periods "
                       f"(--slow-every x --h-fast = {slow_every} x {h_fast:g} = {h_slow:g} s)")


def check_fast(pieces: int, fast: int) -> None:
    """``CliError`` unless ``1 <= fast <= pieces - 1`` (both layers need a piece)."""
    if pieces < 2:
        raise CliError(f"--pieces must be >= 2 for a fast/slow split, got {pieces}")
    if not 1 <= fast <= pieces - 1:
        raise CliError(f"--fast must be in 1..{pieces - 1} (pieces - 1: the slow layer needs "
                       f"a piece), got {fast}")


# ---------------------------------------------------------------- the digital loop

def add_digital(ap, *, noise_default=None, delay_default: float = 0.0, u_max: bool = True):
    """Add the digital loop's options to ``ap``: ``--noise Q_STD,QD_STD`` (measurement
    noise on the sampled strains and strain rates; default ``noise_default``, a pair, or
    none), ``--noise-seed SEED`` (default 0), ``--delay S`` (measurement delay, a whole
    number of fast periods; default ``delay_default``), ``--floor F`` (the settling rule's
    noise floor, strain: :func:`settling_floor`) and, with ``u_max``, ``--u-max U``
    (torque saturation; default none). The values stay as given until
    :func:`check_digital` checks them (so that a bad one is a one-line ``CliError``)."""
    noise_text = "none" if noise_default is None else ",".join(f"{v:g}" for v in noise_default)
    g = ap.add_argument_group(f"digital loop (soro_spt.simulate's noise=, delay="
                              f"{', u_max=' if u_max else ''})")
    g.add_argument("--noise", default=noise_default, metavar="Q_STD,QD_STD",
                   help="measurement noise: standard deviations on the sampled strains and "
                        f"strain rates, two finite numbers >= 0 (default {noise_text})")
    g.add_argument("--noise-seed", default=0, metavar="SEED",
                   help="seed of the noise, an integer >= 0 (default 0)")
    g.add_argument("--delay", default=delay_default, metavar="S",
                   help="measurement delay, s: a whole number >= 0 of fast periods, shorter "
                        f"than the horizon (default {delay_default:g})")
    g.add_argument("--floor", default=0.0, metavar="F",
                   help="with --noise, the settling rule's noise floor (strain): the band is "
                        "max(2 %% of the initial error, 3 F); F as soro_spt.analysis."
                        "noise_floor(...).final_error predicts it, e.g. python -m "
                        "experiments.noise_delay floor --predict (default 0)")
    if u_max:
        g.add_argument("--u-max", default=None, metavar="U",
                       help="torque saturation |u_i| <= U on every generalised force, a "
                            "finite number > 0 (default none)")
    return ap


def _digital_values(args):
    """``args.noise`` as a pair or ``None``, ``noise_seed`` an int, ``delay`` a float and
    ``u_max`` (where the option exists) a float or ``None``, in place; ``CliError``
    for a value that is none of these. Idempotent."""
    if args.noise is not None:
        text = args.noise.split(",") if isinstance(args.noise, str) else args.noise
        try:
            noise = tuple(float(v) for v in text)
        except ValueError:
            noise = ()
        if len(noise) != 2 or not all(math.isfinite(v) and v >= 0 for v in noise):
            raise CliError(f"--noise must be two finite numbers >= 0, Q_STD,QD_STD (standard "
                           f"deviations of the sampled strains and strain rates), got "
                           f"{args.noise!r}")
        args.noise = noise
    seed = args.noise_seed
    if not isinstance(seed, int) or seed < 0:
        try:
            seed = int(str(seed))
        except ValueError:
            seed = -1
        if seed < 0:
            raise CliError(f"--noise-seed must be an integer >= 0, got {args.noise_seed!r}")
        args.noise_seed = seed
    try:
        delay = float(args.delay)
    except ValueError:
        raise CliError(f"--delay must be a number of seconds (a whole number of fast periods), "
                       f"got {args.delay!r}") from None
    if not (math.isfinite(delay) and delay >= 0):
        raise CliError(f"--delay must be a finite number >= 0 s, got {args.delay!r}")
    args.delay = delay
    try:
        floor = float(args.floor)
    except ValueError:
        floor = math.nan
    if not (math.isfinite(floor) and floor >= 0):
        raise CliError(f"--floor must be a finite number >= 0 (the noise floor, strain), got "
                       f"{args.floor!r}")
    if floor > 0 and args.noise is None:
        raise CliError("--floor widens the settling band for measurement noise: it needs "
                       "--noise")
    args.floor = floor
    if getattr(args, "u_max", None) is not None:
        try:
            u = float(args.u_max)
        except ValueError:
            u = math.nan
        if not (math.isfinite(u) and u > 0):
            raise CliError(f"--u-max must be a finite number > 0, got {args.u_max!r}")
        args.u_max = u


def check_digital(args, *, h_fast: float, t1: float) -> None:
    """``CliError`` (before JAX starts) unless the options of :func:`add_digital` are
    valid for a loop with fast period ``h_fast`` and horizon ``t1`` (s): the noise two
    finite numbers >= 0, the seed an integer >= 0, the delay a whole number >= 0 of fast
    periods (1e-9 relative) shorter than ``t1``, ``u_max`` finite and > 0. Leaves the
    parsed values in ``args``."""
    _digital_values(args)
    r = args.delay / h_fast
    if abs(r - round(r)) > 1e-9 * max(1.0, r):
        raise CliError(f"--delay must be a whole number >= 0 of fast periods (h_fast = "
                       f"{h_fast:g} s), got {args.delay:g} s ({r:.6g} periods)")
    if args.delay >= t1:
        raise CliError(f"--delay must be shorter than the horizon (t1 = {t1:g} s), got "
                       f"{args.delay:g} s")


def measurement_noise(args, scale: float = 1.0):
    """``soro_spt.Noise`` of ``args.noise`` (times ``scale``) seeded ``args.noise_seed``
    (imports JAX: after :func:`start_jax`)."""
    import jax

    import soro_spt

    _digital_values(args)
    q_std, qd_std = args.noise
    return soro_spt.Noise(jax.random.key(args.noise_seed), q_std=scale * q_std,
                          qd_std=scale * qd_std)


def digital_kwargs(args) -> dict:
    """:func:`soro_spt.simulate`'s keywords of the options of :func:`add_digital`, only
    those set: ``noise`` (:func:`measurement_noise`), ``delay`` (when > 0), ``u_max``
    (imports JAX where there is noise: after :func:`start_jax`)."""
    _digital_values(args)
    out = {}
    if args.noise is not None:
        out["noise"] = measurement_noise(args)
    if args.delay:
        out["delay"] = args.delay
    if getattr(args, "u_max", None) is not None:
        out["u_max"] = args.u_max
    return out


def settling_floor(args) -> float:
    """``--floor``: the noise floor (strain) of the settling rule, the ``floor=`` of
    ``soro_spt.analysis.metrics`` and ``model_error_run`` (0: the plain 2 % band)."""
    _digital_values(args)
    return args.floor


def digital_config(args) -> dict:
    """The options of :func:`add_digital` for a JSON record: ``noise`` (a list or
    ``None``), ``noise_seed``, ``delay`` (s), ``floor`` (strain) and, where the option
    exists, ``u_max``."""
    _digital_values(args)
    out = dict(noise=None if args.noise is None else list(args.noise),
               noise_seed=args.noise_seed, delay=args.delay, floor=args.floor)
    if hasattr(args, "u_max"):
        out["u_max"] = args.u_max
    return out


# ---------------------------------------------------------------- outputs

def check_writable(*, json_path=None, folders=()) -> None:
    """``CliError`` unless ``json_path``'s folder and every folder can be created and written."""
    targets = list(folders)
    if json_path:
        targets.append(os.path.dirname(os.path.abspath(json_path)))
    for d in targets:
        if not d:
            continue
        try:
            os.makedirs(d, exist_ok=True)
            with tempfile.TemporaryFile(dir=d):
                pass
        except OSError as err:
            raise CliError(f"cannot write to {d!r}: {err.strerror or err}") from None


# ---------------------------------------------------------------- JAX start-up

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


# ---------------------------------------------------------------- numbers

def fmt(x, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits; ``-`` for ``None``/NaN. Between 10^digits
    and 10^6 the number is written out (``1230``, not ``1.23e+03``)."""
    if x is None:
        return "-"
    if isinstance(x, (bool, int)) and not isinstance(x, bool):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return "-" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    rounded = float(f"{v:.{digits}g}")
    if 10 ** digits <= abs(rounded) < 1e6:
        return f"{rounded:.0f}"
    return f"{v:.{digits}g}"


def table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """Aligned text table: ``columns`` are ``(key, header)``; values through :func:`fmt`."""
    cells = [[h for _, h in columns]] + [[r.get(k) if isinstance(r.get(k), str) else fmt(r.get(k))
                                          for k, _ in columns] for r in rows]
    widths = [max(len(str(row[i])) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(str(c).rjust(w) for c, w in zip(row, widths)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ---------------------------------------------------------------- entry points

def main(entry, argv=None):
    """Run ``entry(argv)``; user errors become one line ``error: ...`` and exit 2."""
    try:
        return entry(argv)
    except CliError as err:
        sys.stderr.write(f"error: {err}\n")
        sys.exit(2)
    except (ValueError, TypeError) as err:
        if os.environ.get("SORO_SPT_TRACEBACK"):
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        sys.stderr.write(f"error: {first}\n")
        sys.exit(2)
