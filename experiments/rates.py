r"""Sampled-data stability at the target: spectral radius of the closed loop over one
slow period, on a grid of fast periods ``h_f`` and rate ratios ``m = h_s / h_f``.

    python -m experiments.rates --quick
    python -m experiments.rates --controllers spt pd --holds torque
    python -m experiments.rates --quick --holds torque --delays 0 1 2

For each controller (soro_spt.control.registry, experiment 1's gains on its arm:
6 pieces, 4 fast / 2 slow, experiments/paper.py) and each hold (``acceleration``:
targets held, torque re-formed from the model between samples; ``torque``: zero-order
hold of the torque), the closed loop of :func:`soro_spt.simulate` over one slow period,
``z = (q, qd, held) -> z+``, is linearised at the target equilibrium (``q = q^d``,
``qd = 0``, the controller's steady held values; the held values that the first sample
of a period overwrites drop out). The target is stable for the sampled loop iff the
spectral radius of that Jacobian is below 1.

The map is soro_spt.analysis.period_map: ``jax.jacfwd`` through one slow period of
:func:`soro_spt.simulate` itself (forward mode), two-sided about the fixed point (at the
equilibrium exactly the solver would take one step per period and the tangent would be
the integrator's). One compiled program per controller, hold and grid point (the time
grid is static in the simulator). tests/test_rates.py checks the prediction against
perturbed simulations.

``--delays K ...`` (default 0): measurement delays in fast periods, one map each
(period_map's ``delay=``, the delay line in the state). The digital loop's other
options (--noise, --u-max) do not apply: the map is deterministic, at the target.

Rows (--json): controller, hold, h_fast, slow_every, h_slow, delay (fast periods),
spectral_radius, stable, dominant eigenvalue, fixed-point residual. Figure:
--out/rates.png (delay 0; rates_delay<K>.png for the others), one panel per controller
and hold, the radius as colour and its level 1 as a black contour. Docs:
docs/sampled_data.md.
"""

from __future__ import annotations

import itertools
import os
import time

from experiments import cli, paper, records, runtime

CONFIG = paper.EXPERIMENT_1
HOLDS = ("acceleration", "torque")
#: The full grid: fast periods (s) and rate ratios.
H_FAST = (2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2)
SLOW_EVERY = (1, 2, 5, 10, 20)
#: --quick: the corners the issue names (1 ms and 10 ms, m = 1 and 10) and 3 ms.
QUICK_H_FAST = (1e-3, 3e-3, 1e-2)
QUICK_SLOW_EVERY = (1, 10)
#: --quick: the paper's two laws (--controllers for the others).
QUICK_CONTROLLERS = ("pd", "spt")
QUICK_COST = ("the paper's two laws (pd, spt; --controllers for more), both holds, on a "
              "3 x 2 grid (h_f = 1, 3, 10 ms; m = 1, 10): 24 one-period maps, each a "
              "compiled program of its own (seconds each from the compilation cache)")


# ---------------------------------------------------------------- command line

def _parse(argv):
    ap = cli.parser("experiments.rates", __doc__, quick=QUICK_COST)
    names = list(cli.CONTROLLER_NAMES)
    ap.add_argument("--controllers", nargs="+", choices=names, default=None, metavar="NAME",
                    help=f"controllers (default all: {' '.join(names)}; --quick: "
                         f"{' '.join(QUICK_CONTROLLERS)})")
    ap.add_argument("--holds", nargs="+", choices=HOLDS, default=list(HOLDS),
                    help="holds (default both)")
    ap.add_argument("--h-fast", type=cli.positive, nargs="+", default=None, metavar="S",
                    help=f"fast periods, s (default {' '.join(f'{h:g}' for h in H_FAST)})")
    ap.add_argument("--slow-every", type=cli.positive_int, nargs="+", default=None,
                    metavar="M", help="rate ratios h_s / h_f (default "
                                      f"{' '.join(str(m) for m in SLOW_EVERY)})")
    ap.add_argument("--delays", type=cli.nonnegative_int, nargs="+", default=[0], metavar="K",
                    help="measurement delays in fast periods, integers >= 0, one map each "
                         "(default 0)")
    a = ap.parse_args(argv)
    a.controllers = a.controllers or list(QUICK_CONTROLLERS if a.quick else names)
    a.h_fast = sorted(set(a.h_fast or (QUICK_H_FAST if a.quick else H_FAST)))
    a.slow_every = sorted(set(a.slow_every or (QUICK_SLOW_EVERY if a.quick else SLOW_EVERY)))
    a.delays = sorted(set(a.delays))
    return a


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=() if a.no_figures else (a.out,))
    runtime.start_jax(a)
    from soro_spt.analysis import period_map, spectral_radius

    arm, partition, reference = paper.setup(CONFIG)
    rows, timings = [], {}
    t_all = time.perf_counter()
    for name in a.controllers:
        ctrl = paper.controller(name, CONFIG, partition)
        t0 = time.perf_counter()
        for hold, h, m, d in itertools.product(a.holds, a.h_fast, a.slow_every, a.delays):
            late = f", delay {d} periods" if d else ""
            with runtime.compiling(f"{name}, {hold} hold, h_f = {h:g} s, m = {m}{late}: the "
                               f"one-period map"):
                pm = period_map(arm, ctrl, reference, h_fast=h, slow_every=m, hold=hold,
                                delay=d * h)
            rho, lam = spectral_radius(pm.jacobian)
            rows.append(dict(controller=name, hold=hold, h_fast=h, slow_every=m, h_slow=h * m,
                             delay=d, spectral_radius=rho, stable=rho < 1,
                             eigenvalue=[lam.real, lam.imag], fixed_point_residual=pm.residual))
        timings[name] = time.perf_counter() - t0
        points = len(a.holds) * len(a.h_fast) * len(a.slow_every) * len(a.delays)
        print(f"{name}: {points} grid points in {cli.fmt(timings[name])} s", flush=True)
    wall = time.perf_counter() - t_all
    from soro_spt import plotting

    shown = [dict(r, radius=plotting.radius_label(r["spectral_radius"]),
                  verdict="stable" if r["stable"] else "unstable") for r in rows]
    print(cli.table(shown, [("controller", "ctrl"), ("hold", "hold"), ("h_fast", "h_f (s)"),
                            ("slow_every", "m"), ("delay", "delay"), ("radius", "radius"),
                            ("verdict", ""),
                            ("fixed_point_residual", "fixed-point residual")]))
    figs = []
    if not a.no_figures:
        for d in a.delays:
            fname = "rates.png" if d == 0 else f"rates_delay{d}.png"
            figs.append(plotting.spectral_radius_map([r for r in rows if r["delay"] == d],
                                                     os.path.join(a.out, fname)))
        print("figures:" if len(figs) > 1 else "figure:", ", ".join(figs))
    print(f"wall time {cli.fmt(wall)} s")
    records.write_json(
        a.json, experiment="rates", command=records.command_line("experiments.rates", argv),
        config=dict(arm="paper", pieces=CONFIG["pieces"], fast=CONFIG["fast"],
                    kp=CONFIG["kp"], kd=CONFIG["kd"], strain=list(CONFIG["strain"]),
                    controllers=a.controllers, holds=a.holds, h_fast=a.h_fast,
                    slow_every=a.slow_every, delays=a.delays,
                    method="soro_spt.analysis.period_map: jax.jacfwd through one slow "
                           "period of soro_spt.simulate, two-sided about the fixed point",
                    target="q = q^d, qd = 0, held after one slow period of samples there"),
        units={"fixed_point_residual": "max |P(z) - z| (state and held values)",
               "delay": "fast periods (of the row's h_fast)"},
        rows=rows, wall_time=wall, timings=timings, figures=figs)
    if a.json:
        print("json:", a.json)
    return rows


if __name__ == "__main__":
    main()
