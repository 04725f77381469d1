"""Noise and delay together on experiment 1 (or 2): why the robust regulator diverges,
and the estimator that survives both.

    python -m experiments.noise_delay table     # the issue's table, and the estimated law
    python -m experiments.noise_delay growth    # out-of-plane perturbations through the transient
    python -m experiments.noise_delay floor     # the noise floor at the target, measured
    python -m experiments.noise_delay floor --predict   # ... and the linearisation's
    python -m experiments.noise_delay box       # the estimated law on the model box

Experiment 1 (6 pieces, 4 fast / 2 slow, torques held at h_f = 0.01 s, h_s = 0.1 s, from
the straight rod, 20 s; ``--experiment 2``: 10 pieces, 6 fast / 4 slow, the five-axis set
point and its 8 s path), the robust regulator (soro_spt.control.registry) shaped on a
model with errors (``--member``, default E +7 %, viscosity -10 %, density -5.5 %, tip
load +8 %), measurement noise ``--noise Q_STD,QD_STD`` (default 1e-4,1e-3, seed
``--noise-seed``) and delay ``--delay`` (default 0.01 s, one fast period).

- ``table``: status, final error, settling time of the raw regulator with
  ``u_max = 600``, the delay, the noise, both, both with ``u_max = 900``; then the
  regulator with its estimator (soro_spt.control.Estimated) with both.
- ``growth``: no noise; the straight rod plus ``eps`` times a seeded Gaussian in every
  strain (``eps`` = 1e-8, 1e-4), with and without the delay: the largest out-of-plane
  strain (|kappa_x|, |kappa_y|: zero by symmetry in the unperturbed run, up to round-off) and the status.
- ``floor``: from the target (the settled state of a noise-free delayed run), the
  noisy run's mean and largest ``max_i |q_i - q^d_i|`` after 5 s, raw and estimated;
  ``--predict``: also soro_spt.analysis.noise_floor (the linearised period map with
  its noise Jacobian; slow: the Jacobian of a slow period of the estimated loop).
- ``box``: the estimated regulator (``--raw``: the regulator on the raw measurements)
  on the 25 members of the box (E and viscosity +-20 %, density and tip load +-10 %:
  exact, singles, the 16 corners) with noise and delay, one compiled program run per
  member; ``--predict``: first the estimated loop's
  predicted floor on the exact model, used by the settling rule of every member.

``--ramp S``: the regulator approaches the set point over an S-second path
(ScheduledStrainRegulator; default the experiment's: none for 1, 8 s for 2; 0: none). ``--estimator KEY=VALUE``:
Estimated.design's ``acceleration_std``, ``disturbance_std``, ``substeps``, and
``path_points`` K (the filter's gain designed at K points of the regulator's path,
interpolated in time: Estimated, "A gain along a path"). Settling
is the experiments' rule (2 % of the initial error, held >= 2 s to the end), its band
widened to 3 F with ``--floor F`` (the noise floor, strain) where that is larger.
The loop and the four studies are soro_spt.analysis.noise_delay's.
Docs: docs/sampled_data.md, "Noise and delay".
"""

from __future__ import annotations

from experiments import cli, digital, paper, records, runtime

NAME = "noise_delay"
WHAT = ("table", "growth", "floor", "box")
#: The model of the issue's table: E +7 %, viscosity -10 %, density -5.5 %, tip load +8 %.
MEMBER = dict(young=0.07, viscosity=-0.10, density=-0.055, tip_force=0.08)
#: The box of experiments.robust_box.
BOX = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
ESTIMATOR = dict(acceleration_std=10.0, disturbance_std=1.0)
ESTIMATOR_KEYS = ("acceleration_std", "disturbance_std", "substeps", "path_points")
GROWTH_EPS = (1e-8, 1e-4)
SOLVER = dict(rtol=1e-6, atol=1e-8, max_steps=4096)
QUICK_COST = "2 s instead of 20 (table, floor, box: the exact model and two corners)"


def _arguments():
    ap = cli.parser(f"experiments.{NAME}", __doc__, quick=QUICK_COST)
    ap.add_argument("what", choices=WHAT, nargs="?", default="table",
                    help="what to measure (default %(default)s)")
    digital.add_digital(ap, noise_default=(1e-4, 1e-3), delay_default=0.01, u_max=False)
    ap.add_argument("--t1", type=cli.positive, default=20.0, metavar="S",
                    help="horizon, s (default %(default)s)")
    ap.add_argument("--experiment", type=int, choices=(1, 2), default=1,
                    help="the paper's experiment (default %(default)s)")
    ap.add_argument("--ramp", type=cli.finite, default=None, metavar="S",
                    help="the regulator's path to the set point, s (default the "
                         "experiment's: 0 for 1, 8 for 2)")
    ap.add_argument("--gain", action="append", default=[], metavar="KEY=VALUE",
                    help="a gain of the robust regulator (soro_spt.control.registry: omega, "
                         "zeta, gravity_margin, ki, ...), repeatable")
    ap.add_argument("--member", action="append", default=[], metavar="KEY=VALUE",
                    help="the controller model's relative errors (young, viscosity, density, "
                         "tip_force; default the issue's)")
    ap.add_argument("--estimator", action="append", default=[], metavar="KEY=VALUE",
                    help="Estimated.design's acceleration_std, disturbance_std, substeps; "
                         "path_points K (the gain along the regulator's path)")
    ap.add_argument("--raw", action="store_true",
                    help="box: the regulator on the raw measurements, no estimator")
    ap.add_argument("--predict", action="store_true",
                    help="floor: also the linearised loop's noise floor; box: the estimated "
                         "loop's, for the settling rule (slow)")
    return ap


def _check(a, cfg):
    h = cfg["h_fast"]
    digital.check_digital(a, h_fast=h, t1=a.t1)
    if a.what == "growth" and a.experiment != 1:
        raise cli.CliError("growth measures the out-of-plane strains of experiment 1's planar "
                           "run; experiment 2's set point is not planar")
    if a.ramp is None:
        a.ramp = float(cfg.get("robust_gains", {}).get("ramp", 0.0))
    if a.ramp < 0:
        raise cli.CliError(f"--ramp must be >= 0 s, got {a.ramp:g}")
    cli.check_schedule(a.t1, h, cfg["slow_every"])
    member = (dict.fromkeys(MEMBER, 0.0) | cli.key_values(a.member, "--member",
                                                          allowed=tuple(MEMBER))
              if a.member else dict(MEMBER))
    est = cli.key_values(a.estimator, "--estimator", allowed=ESTIMATOR_KEYS)
    if "substeps" in est:
        s = est["substeps"]
        if s != int(s) or s < 1:
            raise cli.CliError(f"--estimator substeps must be an integer >= 1, got {s:g}")
        est["substeps"] = int(s)
    if "path_points" in est:
        k = est["path_points"]
        if k != int(k) or k < 2:
            raise cli.CliError(f"--estimator path_points must be an integer >= 2, got {k:g}")
        if a.ramp <= 0:
            raise cli.CliError("--estimator path_points designs the filter along the "
                               "regulator's path: give a path with --ramp S > 0")
        est["path_points"] = int(k)
    a.gains = cli.gain_values(a.gain)
    if a.raw and (a.what != "box" or a.predict or est):
        raise cli.CliError("--raw is box's regulator without its estimator: no --predict, no "
                           "--estimator")
    if "ramp" in a.gains:
        raise cli.CliError("--gain ramp: give the path with --ramp S")
    return member, dict(ESTIMATOR, **est)


def _loop(a, cfg, estimator):
    """The library's loop (soro_spt.analysis.NoiseDelayLoop) of the options."""
    from soro_spt.analysis import NoiseDelayLoop

    arm, partition, ref = paper.setup(cfg)
    return NoiseDelayLoop(
        arm, ref, lambda model: paper.controller("robust", cfg, partition, model=model,
                                                 ramp=a.ramp, **a.gains),
        h_fast=cfg["h_fast"], slow_every=cfg["slow_every"], t1=a.t1, noise=a.noise,
        noise_seed=a.noise_seed, delay=a.delay, estimator=estimator, floor=a.floor,
        hold="torque", **SOLVER)


def _show_floor(fl, seconds):
    print(f"predicted floor (exact model): mean max|e| {fl.final_error:.3g}, 95 % "
          f"{fl.final_error_95:.3g}, RMS {fl.rms:.3g}, radius {fl.spectral_radius:.6g} "
          f"({seconds:.0f} s)", flush=True)


def _study(a, loop, model):
    """The rows of ``a.what`` (soro_spt.analysis.noise_delay), each printed when done."""
    from soro_spt import analysis

    def show(row):
        _print_last([row])

    if a.what == "table":
        return analysis.noise_delay_table(loop, model, progress=show)
    if a.what == "growth":
        return analysis.noise_delay_growth(loop, model, seed=a.noise_seed, eps=GROWTH_EPS,
                                           progress=show)
    if a.what == "floor":
        return analysis.noise_delay_floor(loop, model, predict=a.predict, progress=show)
    groups = ("nominal",) if a.quick else ("nominal", "singles", "corners")
    rows, seconds = analysis.noise_delay_box(loop, BOX, groups, estimated=not a.raw,
                                             predict=a.predict, progress=show,
                                             predicted=_show_floor)
    law = "raw" if a.raw else f"estimated, {rows[0]['substeps']} RK4 substeps"
    print(f"{len(rows)} members in {seconds:.0f} s ({law})", flush=True)
    return rows


COLUMNS = [("law", "law"), ("added", "added"), ("member", "member"), ("delay", "delay"),
           ("eps", "eps"), ("status", "status"), ("final_error", "final error"),
           ("settling_time", "settling (s)"), ("mean_error", "mean error"),
           ("largest_error", "largest error"), ("predicted_floor", "predicted floor"),
           ("peak_error", "peak error"), ("peak_out_of_plane", "peak out of plane"),
           ("peak_out_of_plane_time", "at (s)"), ("failure_time", "failed at (s)")]


def _print_last(rows):
    r = rows[-1]
    shown = {k for k, _ in COLUMNS} | {"peak_torque"}
    print("  " + ", ".join(f"{k}={cli.fmt(v)}" for k, v in r.items() if k in shown),
          flush=True)


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _arguments().parse_args(argv)
    cfg = dict(paper.EXPERIMENT_1 if a.experiment == 1 else paper.EXPERIMENT_2)
    if a.quick:
        a.t1 = 2.0
    member, estimator = _check(a, cfg)
    cli.check_writable(json_path=a.json)
    runtime.start_jax(a)
    from soro_spt.analysis import model_arm
    from soro_spt.control import registry

    registry.check_gains("robust", a.gains)
    loop = _loop(a, cfg, estimator)
    model = model_arm(cfg["pieces"], member)
    print(f"experiment {a.experiment}, robust regulator (ramp {a.ramp:g} s, gains {a.gains or 'default'}) "
          f"on model errors {member}, "
          f"noise {a.noise}, delay {a.delay:g} s, {a.t1:g} s; "
          f"{'no estimator (--raw)' if a.raw else f'estimator {estimator}'}",
          flush=True)
    rows = _study(a, loop, model)
    used = [(k, h) for k, h in COLUMNS if any(k in r for r in rows)]
    print(cli.table(rows, used))
    if a.what == "box":
        ok = [r for r in rows if r["status"] == 0]
        settled = [r for r in ok if r["settling_time"] is not None]
        worst = max((r["final_error"] for r in ok), default=None)
        print(f"status 0: {len(ok)}/{len(rows)}, settled: {len(settled)}, worst final error "
              f"{cli.fmt(worst)}, slowest settling "
              f"{cli.fmt(max((r['settling_time'] for r in settled), default=None))} s")
    config = dict(experiment=a.experiment, what=a.what, member=member, noise=list(a.noise),
                  noise_seed=a.noise_seed, delay=a.delay, t1=a.t1, ramp=a.ramp, gains=a.gains,
                  estimator=None if a.raw else estimator, raw=a.raw, solver=SOLVER,
                  band=records.SETTLING_BAND, floor=a.floor,
                  floor_factor=records.SETTLING_FLOOR_FACTOR,
                  min_dwell=records.SETTLING_MIN_DWELL)
    records.write_json(a.json, experiment=NAME, command=records.command_line(
        f"experiments.{NAME}", argv), config=config, rows=rows)
    return rows


if __name__ == "__main__":
    main()
