"""The one command line of every experiment and benchmark.

- :func:`parser`: ``--quick``, ``--json``, ``--out``, ``--no-figures``, ``--no-cache``,
  ``--no-fast-loops``; ``--help`` imports no JAX; a bad value is one line
  ``error: ...`` and exit status 2.
- :func:`main`: runs an entry point; a ``ValueError``/``TypeError`` raised by the
  library on user input, or a failed output check, becomes one line ``error: ...``
  and exit 2 (``SORO_SPT_TRACEBACK=1`` shows the traceback instead).
- :func:`start_jax`: the one place where float64, the persistent compilation cache,
  the XLA loop flag and the number of host devices are set, before JAX starts.
- :func:`check_writable`: output folders are checked before anything is computed.
- :func:`compiling`: prints ``compiling <what> ... (N s)``.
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
           "CliError", "positive", "positive_int", "nonnegative_int"]


class CliError(Exception):
    """A bad command-line value found after parsing (shown as one line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message)
        sys.stderr.write(f"error: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def parser(prog: str, doc: str, *, quick: str = "small configuration") -> argparse.ArgumentParser:
    """The shared parser. ``quick`` says what ``--quick`` runs and what it costs."""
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
    ap.add_argument("--no-fast-loops", action="store_true",
                    help="do not ask XLA:CPU to compile small loops into one kernel "
                         "(docs/performance.md, 'Loops as one kernel')")
    return ap


# ---------------------------------------------------------------- argument types

def positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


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


def start_jax(args=None, *, host_devices: int | None = None, fast_loops: bool = False):
    """Configure and import JAX (call before anything imports it); returns ``jax``.

    float64 on; the persistent compilation cache unless ``args.no_cache`` (a folder
    that cannot be written gives a warning and no cache); ``host_devices`` CPU devices
    (e.g. ``os.cpu_count()`` for sweeps); the XLA:CPU small-loop flag when
    ``fast_loops`` and not ``args.no_fast_loops``. Each choice is printed once.
    """
    if "jax" in sys.modules:
        raise RuntimeError("start_jax must run before JAX is imported")
    flags = os.environ.get("XLA_FLAGS", "")
    if host_devices and host_devices > 1 and "device_count" not in flags:
        flags += f" --xla_force_host_platform_device_count={int(host_devices)}"
    if fast_loops and not getattr(args, "no_fast_loops", False) and "small_while_loop" not in flags:
        flags += " " + _FAST_LOOPS
    if flags.strip():
        os.environ["XLA_FLAGS"] = flags.strip()
    import jax

    jax.config.update("jax_enable_x64", True)
    if not getattr(args, "no_cache", False):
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
    yield
    print(f" ({time.perf_counter() - t0:.1f} s)", flush=True)


# ---------------------------------------------------------------- numbers

def fmt(x, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits; ``-`` for ``None``/NaN."""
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
