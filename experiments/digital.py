"""The digital loop's command-line options, shared by every program that has them.

- :func:`add_digital`: ``--noise Q_STD,QD_STD``, ``--noise-seed``, ``--delay S``,
  ``--u-max U``, ``--floor F``;
- :func:`check_digital`: their values against the schedule, before JAX starts (one
  line, exit 2 through :func:`experiments.cli.main`);
- :func:`digital_kwargs`: ``soro_spt.simulate``'s ``noise=``, ``delay=``, ``u_max=``;
  :func:`measurement_noise`: the sensor model; :func:`settling_floor`: the settling
  rule's floor; :func:`digital_config`: their record for the JSON.
"""

from __future__ import annotations

import math

from experiments.cli import CliError

__all__ = ["add_digital", "check_digital", "measurement_noise", "digital_kwargs",
           "settling_floor", "digital_config"]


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
