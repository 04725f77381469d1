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
  strain (|kappa_x|, |kappa_y|: zero by symmetry in the unperturbed run) and the status.
- ``floor``: from the target (the settled state of a noise-free delayed run), the
  noisy run's mean and largest ``max_i |q_i - q^d_i|`` after 5 s, raw and estimated;
  ``--predict``: also soro_spt.analysis.noise_floor (the linearised period map with
  its noise Jacobian: minutes to hours on a loaded CPU).
- ``box``: the estimated regulator on the 25 members of the box (E and viscosity
  +-20 %, density and tip load +-10 %: exact, singles, the 16 corners) with noise and
  delay, one compiled program run per member; ``--predict``: first the estimated loop's
  predicted floor on the exact model, used by the settling rule of every member.

``--ramp S``: the regulator approaches the set point over an S-second path
(ScheduledStrainRegulator; default the experiment's: none for 1, 8 s for 2; 0: none). ``--estimator KEY=VALUE``:
Estimated.design's ``acceleration_std``, ``disturbance_std``, ``substeps``. Settling
is the experiments' rule (2 % of the initial error, held >= 2 s to the end), its band
widened to 3 F with ``--floor F`` (the noise floor, strain) where that is larger.
Docs: docs/sampled_data.md, "Noise and delay".
"""

from __future__ import annotations

import time

from experiments import cli, digital, paper, records, runtime

NAME = "noise_delay"
WHAT = ("table", "growth", "floor", "box")
#: The model of the issue's table: E +7 %, viscosity -10 %, density -5.5 %, tip load +8 %.
MEMBER = dict(young=0.07, viscosity=-0.10, density=-0.055, tip_force=0.08)
#: The box of experiments.robust_box.
BOX = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
ESTIMATOR = dict(acceleration_std=10.0, disturbance_std=1.0)
ESTIMATOR_KEYS = ("acceleration_std", "disturbance_std", "substeps")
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
                    help="Estimated.design's acceleration_std, disturbance_std, substeps")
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
    a.gains = cli.gain_values(a.gain)
    if "ramp" in a.gains:
        raise cli.CliError("--gain ramp: give the path with --ramp S")
    return member, dict(ESTIMATOR, **est)


class Loop:
    """Experiment 1's loop: plant, reference, the regulator on a model, the estimator."""

    def __init__(self, a, cfg, estimator):
        self.a, self.cfg, self.estimator = a, cfg, estimator
        self.arm, self.partition, self.ref = paper.setup(cfg)
        self.run_kw = dict(h_fast=cfg["h_fast"], slow_every=cfg["slow_every"], hold="torque",
                           throw=False, **SOLVER)

    def regulator(self, model):
        return paper.controller("robust", self.cfg, self.partition, model=model,
                                ramp=self.a.ramp, **self.a.gains)

    def estimated(self, model, substeps=None):
        from soro_spt.control import Estimated

        kw = dict(self.estimator)
        if substeps is not None:
            kw["substeps"] = kw.get("substeps", substeps)
        q_std, qd_std = self.a.noise
        return Estimated.design(self.regulator(model), model, self.ref,
                                h_fast=self.cfg["h_fast"], delay=self.a.delay,
                                q_std=max(q_std, 1e-12), qd_std=max(qd_std, 1e-12), **kw)

    def predicted(self, ctrl, model):
        """soro_spt.analysis.noise_floor of ``ctrl`` on this loop (slow)."""
        from soro_spt.analysis import noise_floor

        return noise_floor(self.arm, ctrl, self.ref, q_std=self.a.noise[0],
                           qd_std=self.a.noise[1], h_fast=self.cfg["h_fast"],
                           slow_every=self.cfg["slow_every"], delay=self.a.delay,
                           hold="torque", model=model)

    def noise(self, scale=1.0):
        return digital.measurement_noise(self.a, scale)

    def simulate(self, controller, model, **kw):
        import soro_spt

        return soro_spt.simulate(self.arm, controller, self.ref, t1=self.a.t1, model=model,
                                 **self.run_kw, **kw)

    def row(self, sol, **labels):
        """``analysis.run_row`` under the settling rule with ``--floor``, and the peak error."""
        import numpy as np

        from soro_spt import measures
        from soro_spt.analysis import metrics, run_row

        err = np.asarray(measures.strain_error(sol, self.ref))
        row = run_row(sol, self.ref, measured=metrics(sol, self.ref, floor=self.a.floor),
                      **labels)
        return dict(row, peak_error=records.clean(np.nanmax(err)))


def table(loop, model):
    """The issue's rows (raw) and the estimated law with noise and delay."""
    d = loop.a.delay
    raw = loop.regulator(model)
    cases = [("u_max=600", dict(u_max=600.0)), (f"delay={d:g}", dict(delay=d)),
             ("noise", dict(noise=loop.noise())), ("both", dict(noise=loop.noise(), delay=d)),
             ("both, u_max=900", dict(noise=loop.noise(), delay=d, u_max=900.0))]
    rows = []
    for name, kw in cases:
        rows.append(loop.row(loop.simulate(raw, model, **kw), law="raw", added=name))
        _print_last(rows)
    est = loop.estimated(model)
    sol = loop.simulate(est, model, noise=loop.noise(), delay=d)
    rows.append(loop.row(sol, law=f"estimated ({est.substeps} RK4 substeps)", added="both"))
    _print_last(rows)
    return rows


def growth(loop, model):
    """Out-of-plane perturbations through the transient, no noise."""
    import jax

    import soro_spt
    from soro_spt.analysis import peak_strain

    raw = loop.regulator(model)
    rest = soro_spt.rest_strain(loop.arm)
    direction = jax.random.normal(jax.random.key(loop.a.noise_seed), rest.shape, rest.dtype)
    rows = []
    for delay in (0.0, loop.a.delay):
        for eps in (0.0,) + GROWTH_EPS:
            sol = loop.simulate(raw, model, delay=delay, q0=rest + eps * direction)
            peak, when = peak_strain(sol, (0, 1))  # kappa_x, kappa_y
            rows.append(dict(loop.row(sol, delay=delay, eps=eps),
                             peak_out_of_plane=records.clean(peak), peak_out_of_plane_time=when))
            _print_last(rows)
    return rows


def floor(loop, model):
    """The noise floor at the target: measured (raw, estimated) and, with --predict,
    the linearisation's."""
    from soro_spt.analysis import restarted, stationary_error

    d = loop.a.delay
    raw = loop.regulator(model)
    settled = loop.simulate(raw, model, delay=d)
    q0, qd0 = settled.q[-1], settled.qd[-1]
    inner = restarted(settled.held, float(settled.ts[-1]))
    est = loop.estimated(model)
    rows = []
    for law, ctrl, held in (("raw", raw, inner),
                            ("estimated", est, est.taking_over(inner, q0, qd0))):
        sol = loop.simulate(ctrl, model, delay=d, noise=loop.noise(), q0=q0, qd0=qd0,
                            held0=held)
        after = stationary_error(sol, loop.ref, min(5.0, loop.a.t1 / 2))
        rows.append(dict(loop.row(sol, law=law, start="target"), **records.clean(after)))
        if loop.a.predict:
            fl = loop.predicted(ctrl, model)
            rows[-1].update(predicted_floor=fl.final_error, predicted_floor_95=fl.final_error_95,
                            predicted_rms=fl.rms, spectral_radius=fl.spectral_radius)
        _print_last(rows)
    return rows


def box(loop, groups):
    """The estimated law on the box's members (one compiled program, run per member)."""
    from soro_spt.analysis import box_members, model_arm, model_error_run, run_members
    from soro_spt.control import Estimated

    members = box_members(BOX, groups)
    # RK4 steps that resolve the stiffest member's model (a traced model cannot say)
    substeps = max(Estimated.substeps_for(model_arm(loop.cfg["pieces"], e), loop.ref,
                                          loop.cfg["h_fast"]) for _, e in members)
    floor = loop.a.floor
    if loop.a.predict:  # the estimated loop's floor on the exact model, for every member
        exact = model_arm(loop.cfg["pieces"], {})
        t0 = time.perf_counter()
        fl = loop.predicted(loop.estimated(exact, substeps), exact)
        floor = fl.final_error
        print(f"predicted floor (exact model): mean max|e| {floor:.3g}, 95 % "
              f"{fl.final_error_95:.3g}, RMS {fl.rms:.3g}, radius {fl.spectral_radius:.6g} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)

    def member(errors):
        out = model_error_run(loop.arm, loop.ref, loop.cfg["pieces"], errors,
                              lambda m: loop.estimated(m, substeps), t1=loop.a.t1, floor=floor,
                              noise=loop.noise(), delay=loop.a.delay,
                              **{k: v for k, v in loop.run_kw.items() if k != "throw"})
        return {k: out[k] for k in ("status", "final_error", "settling_time", "peak_error",
                                    "peak_torque", "failure_time")}

    t0 = time.perf_counter()
    rows = run_members(member, members, progress=lambda r: _print_last([r]))
    print(f"{len(members)} members in {time.perf_counter() - t0:.0f} s "
          f"({substeps} RK4 substeps)", flush=True)
    return [dict(r, substeps=substeps, floor=floor) for r in rows]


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
    loop = Loop(a, cfg, estimator)
    model = model_arm(cfg["pieces"], member)
    print(f"experiment {a.experiment}, robust regulator (ramp {a.ramp:g} s, gains {a.gains or 'default'}) "
          f"on model errors {member}, "
          f"noise {a.noise}, delay {a.delay:g} s, {a.t1:g} s; estimator {estimator}",
          flush=True)
    if a.what == "box":
        groups = ("nominal",) if a.quick else ("nominal", "singles", "corners")
        rows = box(loop, groups)
    else:
        rows = {"table": table, "growth": growth, "floor": floor}[a.what](loop, model)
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
                  estimator=estimator, solver=SOLVER, band=records.SETTLING_BAND,
                  floor=a.floor, floor_factor=records.SETTLING_FLOOR_FACTOR,
                  min_dwell=records.SETTLING_MIN_DWELL)
    records.write_json(a.json, experiment=NAME, command=records.command_line(
        f"experiments.{NAME}", argv), config=config, rows=rows)
    return rows


if __name__ == "__main__":
    main()
