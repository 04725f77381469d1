"""The one command line of every experiment and benchmark.

- :func:`parser`: ``--quick``, ``--json``, ``--out``, ``--no-figures``, ``--no-cache``,
  ``--fast-loops``; ``--help`` imports no JAX; a bad value is one line
  ``error: ...`` and exit status 2.
- :func:`main`: runs an entry point; a ``ValueError``/``TypeError`` raised by the
  library on user input, or a failed output check, becomes one line ``error: ...``
  and exit 2 (``SORO_SPT_TRACEBACK=1`` shows the traceback instead).
- :func:`check_writable`: output folders are checked before anything is computed.
- argument types and checks: :func:`positive`, :func:`positive_int`, :func:`finite`,
  :func:`fraction`, :func:`key_values` (``KEY=VALUE`` options), :func:`gain_values`,
  :func:`check_schedule`, :func:`check_fast`; ``CONTROLLER_NAMES``.
- :func:`fmt`, :func:`table`: 3 significant digits, aligned columns.

Beside it: :mod:`experiments.runtime` (starting JAX, compiling, timing) and
:mod:`experiments.digital` (the digital loop's options: noise, delay, saturation,
the settling floor).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile

__all__ = ["parser", "main", "check_writable", "fmt", "table", "CliError", "positive",
           "positive_int", "nonnegative_int", "finite", "fraction", "key_values", "gain_values",
           "check_schedule", "check_fast", "CONTROLLER_NAMES"]


#: The registered controllers' names (``soro_spt.control.registry.names()``), spelled
#: here because a parser runs before JAX may be imported
#: (:func:`experiments.runtime.start_jax` sets what must be set first); tests/test_cli.py checks that the two agree.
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
