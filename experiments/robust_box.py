"""The robustness box: one controller against errors in its own model of the arm.

The plant is the paper's arm; the controller's model (``simulate(..., model=...)``)
has Young's modulus and viscosity off by +-20 %, density and tip load by +-10 %:
each singly (8 members), at the 16 corners, and exact (25 members), run as one
vmapped batch (``eqx.filter_vmap`` over the model arms) from the straight rod at rest
to the configuration's set point. The controller's gains are designed on its model
(the robust regulator shapes them from the model's inertia and gravity stiffness).

    python -m experiments.robust_box                        # robust, experiment 1, torque hold
    python -m experiments.robust_box --experiment 2          # along an 8 s path (its default)
    python -m experiments.robust_box --experiment 2 --gain ramp=0 --members nominal
    python -m experiments.robust_box --controller spt --hold acceleration --t1 10
    python -m experiments.robust_box --gain omega=4 --gain ki=0.5 --members nominal singles
    python -m experiments.robust_box --spectral-radius --members nominal

Prints per member: status, final error, settling time (2 % of the initial error,
held for >= 2 s to the end), peak error and peak torque; a summary line (members
settled, slowest settling, worst final error). ``--spectral-radius``: the spectral
radius of the linearised closed loop over one slow period at its fixed point next to
the target (soro_spt.analysis.period_map: the Jacobian of one period of ``simulate``
in (q, qd, held values) by ``jax.jacfwd``; the integral states at their fixed point
for the member's model), instead of the runs.

The digital loop: ``--noise Q_STD,QD_STD`` (``--noise-seed``; the same noise for every
member), ``--delay S`` (whole fast periods), ``--u-max U`` (torque saturation);
``--spectral-radius`` takes the delay and the saturation (its map is noise-free).
"""

from __future__ import annotations

import time

from experiments import cli, digital, paper, records, runtime

NAME = "robust_box"
EXPERIMENTS = {1: paper.EXPERIMENT_1, 2: paper.EXPERIMENT_2}
#: Relative model errors of the box: Young's modulus, viscosity, density, tip load.
DELTAS = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
GROUPS = ("nominal", "singles", "corners")
SOLVER = dict(rtol=1e-6, atol=1e-8, max_steps=4096)
#: Design choices among the gains (static: a new program for each value).
STATIC_GAINS = ("feedforward_rate", "damping", "coupled", "shape_from", "ramp")
QUICK_COST = "experiment 1, the exact model and the two density errors only"


def members(groups=GROUPS):
    """``[(name, {young, viscosity, density, tip_force}: relative error)]`` of the chosen
    groups (:func:`soro_spt.analysis.box_members` of :data:`DELTAS`)."""
    from soro_spt.analysis import box_members

    return box_members(DELTAS, groups)


def _arguments():
    ap = cli.parser(f"experiments.{NAME}", __doc__, quick=QUICK_COST)
    ap.add_argument("--controller", choices=cli.CONTROLLER_NAMES, default="robust",
                    help="the control law (soro_spt.control.registry; default %(default)s)")
    ap.add_argument("--experiment", type=int, choices=sorted(EXPERIMENTS), default=1,
                    help="the paper's configuration (experiments/paper.py; default %(default)s)")
    ap.add_argument("--hold", choices=["acceleration", "torque"], default="torque",
                    help="what the sampler holds between samples (default %(default)s)")
    ap.add_argument("--t1", type=cli.positive, default=20.0, metavar="S",
                    help="horizon, s (default %(default)s)")
    ap.add_argument("--h-fast", type=cli.positive, default=None, metavar="S",
                    help="fast period, s (default the configuration's, 0.01)")
    ap.add_argument("--slow-every", type=cli.positive_int, default=None, metavar="M",
                    help="slow period in fast periods (default the configuration's, 10)")
    ap.add_argument("--members", nargs="+", choices=GROUPS, default=list(GROUPS),
                    help="which members of the box (default all 25)")
    ap.add_argument("--gain", action="append", default=[], metavar="KEY=VALUE",
                    help="a gain of the controller (soro_spt.control.registry), repeatable")
    ap.add_argument("--spectral-radius", action="store_true",
                    help="spectral radius of the linearised one-slow-period map at the target "
                         "(torque hold) instead of the runs")
    digital.add_digital(ap)
    return ap


def _controller(name, cfg, partition, gains, model):
    from experiments.robustness import controller_for

    return controller_for(name, cfg, partition, model, **gains)


#: A member's numbers (soro_spt.analysis.model_error_run).
OUTPUTS = ("settling_time", "final_error", "peak_torque", "status", "peak_error", "steps",
           "failure_time")


def run_box(name, cfg, deltas, gains, *, hold, t1, h_fast, slow_every, floor=0.0, **loop_kw):
    """All members as one vmapped batch: ``(per-member numbers as arrays, wall times)``.
    ``floor``: the settling rule's noise floor (strain); ``loop_kw``: simulate's
    ``noise=``, ``delay=``, ``u_max=`` (the same for every member)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from soro_spt.analysis import model_error_run

    arm, partition, ref = paper.setup(cfg)
    batch = {k: jnp.asarray([d[k] for d in deltas]) for k in DELTAS}

    numbers = {k: jnp.asarray(v) for k, v in gains.items()
               if isinstance(v, float) and k not in STATIC_GAINS}
    choices = {k: v for k, v in gains.items() if k not in numbers}

    def member(delta, numbers):  # numeric gains traced: one executable for any values
        out = model_error_run(arm, ref, cfg["pieces"], delta, lambda model: _controller(
            name, cfg, partition, dict(choices, **numbers), model), t1=t1, h_fast=h_fast,
            slow_every=slow_every, hold=hold, floor=floor, **SOLVER, **loop_kw)
        return {k: out[k] for k in OUTPUTS}

    fn = eqx.filter_jit(eqx.filter_vmap(member, in_axes=(0, None)))
    t0 = time.perf_counter()
    print(f"compiling {len(deltas)} members ...", end="", flush=True)
    compiled = fn.lower(batch, numbers).compile()
    compile_time = time.perf_counter() - t0
    print(f" ({compile_time:.1f} s)", flush=True)
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(batch, numbers))
    return out, compile_time, time.perf_counter() - t0


def spectral_radii(name, cfg, deltas, gains, *, h_fast, slow_every, **settings):
    """Spectral radius of the one-slow-period map at its fixed point next to the target,
    torque held, per member (:func:`soro_spt.analysis.period_map`: the integral states
    at their fixed point for the member's model; ``settings``: its ``delay=``, ``u_max=``)."""
    from soro_spt.analysis import model_arm, period_map

    arm, partition, ref = paper.setup(cfg)
    out = []
    for _, delta in deltas:
        model = model_arm(cfg["pieces"], delta)
        ctrl = _controller(name, cfg, partition, gains, model)
        pm = period_map(arm, ctrl, ref, h_fast=h_fast, slow_every=slow_every, hold="torque",
                        model=model, **settings)
        out.append(dict(spectral_radius=pm.spectral_radius, fixed_point_residual=pm.residual))
    return out


COLUMNS = [("member", "model error"), ("outcome", "status"), ("final_error", "final error"),
           ("settling_time", "settling (s)"), ("peak_error", "peak error"),
           ("peak_torque", "peak |u|"), ("steps", "steps")]


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _arguments().parse_args(argv)
    cfg = dict(EXPERIMENTS[a.experiment])
    groups = a.members
    box = members(groups)
    if a.quick:
        cfg, box = dict(paper.EXPERIMENT_1), [m for m in members() if m[0] in
                                              ("exact", "density +10%", "density -10%")]
    h_fast = a.h_fast or cfg["h_fast"]
    slow_every = a.slow_every or cfg["slow_every"]
    gains = cli.gain_values(a.gain)
    digital.check_digital(a, h_fast=h_fast, t1=a.t1)
    if a.spectral_radius and a.noise is not None:
        raise cli.CliError("--spectral-radius linearises the noise-free loop: --noise does "
                           "not apply (--delay and --u-max do)")
    cli.check_writable(json_path=a.json)
    runtime.start_jax(a)
    from soro_spt.control import registry

    registry.check_gains(a.controller, gains)
    import numpy as np

    label = (f"{a.controller}, experiment {a.experiment if not a.quick else 1} "
             f"({cfg['pieces']} pieces, {cfg['fast']} fast), hold={a.hold}, h_f = {h_fast:g} s, "
             f"h_s = {h_fast * slow_every:g} s" + (f", gains {gains}" if gains else ""))
    print(label, flush=True)
    config = dict(controller=a.controller, experiment=a.experiment, pieces=cfg["pieces"],
                  fast=cfg["fast"], strain=list(cfg["strain"]), hold=a.hold, t1=a.t1,
                  h_fast=h_fast, h_slow=h_fast * slow_every, gains=gains, deltas=DELTAS,
                  solver=SOLVER, band=records.SETTLING_BAND,
                  min_dwell=records.SETTLING_MIN_DWELL, **digital.digital_config(a))
    command = records.command_line(f"experiments.{NAME}", argv)
    loop_kw = digital.digital_kwargs(a)
    if a.spectral_radius:
        radii = spectral_radii(a.controller, cfg, box, gains, h_fast=h_fast,
                               slow_every=slow_every, **loop_kw)
        rows = [dict(member=n, **{k: v for k, v in d.items()}, **r)
                for (n, d), r in zip(box, radii)]
        print(cli.table(rows, [("member", "model error"), ("spectral_radius", "rho"),
                               ("fixed_point_residual", "fixed-point residual")]))
        records.write_json(a.json, experiment=NAME, command=command, config=config, rows=rows)
        return rows
    out, compile_time, run_time = run_box(a.controller, cfg, [d for _, d in box], gains,
                                          hold=a.hold, t1=a.t1, h_fast=h_fast,
                                          slow_every=slow_every,
                                          floor=digital.settling_floor(a), **loop_kw)
    out = {k: np.asarray(v) for k, v in out.items()}
    rows = []
    for i, (n, d) in enumerate(box):
        row = dict(member=n, **d)
        row.update({k: (float(v[i]) if np.isfinite(v[i]) else None) for k, v in out.items()
                    if k not in ("status", "steps")})
        row.update(status=int(out["status"][i]), steps=int(out["steps"][i]))
        row["outcome"] = (f"failed at {cli.fmt(row['failure_time'])} s" if row["status"] else
                          ("ok" if row["settling_time"] is not None else "ok, not settled"))
        rows.append(row)
    print(cli.table(rows, COLUMNS))
    settled = [r for r in rows if r["status"] == 0 and r["settling_time"] is not None]
    finals = [r["final_error"] for r in rows if r["final_error"] is not None]
    summary = dict(members=len(rows), settled=len(settled),
                   slowest_settling=max((r["settling_time"] for r in settled), default=None),
                   worst_final_error=max(finals) if len(finals) == len(rows) else None,
                   compile_time=compile_time, run_time=run_time)
    print(f"settled {summary['settled']} / {summary['members']}; slowest settling "
          f"{cli.fmt(summary['slowest_settling'])} s; worst final error "
          f"{cli.fmt(summary['worst_final_error'])}; compile {compile_time:.1f} s, run "
          f"{run_time:.1f} s")
    records.write_json(a.json, experiment=NAME, command=command, config=config, rows=rows,
                       summary=summary)
    return rows


if __name__ == "__main__":
    main()
