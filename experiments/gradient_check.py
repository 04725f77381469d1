"""The closed-loop gradient against central differences on a stiff PD loop.

    python -m experiments.gradient_check            # the four configurations below
    python -m experiments.gradient_check --quick    # the stiff one alone (3 s, Dopri5, 50 ms)

The loop: the paper's arm (3 pieces by default), the set point [0, 0, 0.2, 1, 0.3, 0] on
every piece, PDController(kp=40, kd=20) re-formed between samples (hold
"acceleration"), one rate; the cost J = int e^T e + 0.01 |e_dot|^2 + 1e-6 |u|^2 dt. For
each configuration (horizon, fast period, solver) it prints J, dJ/dlog(gain) by forward
mode (jax.jvp) and reverse mode (jax.grad) and by central differences (h = 1e-5 in log
gain), their largest relative error (soro_spt.analysis.check_gradient), and the
integrator's steps per period when the run is only simulated (differentiation=None)
and when it is differentiated (the steps capped inside the explicit method's stability
region). JSON rows (--json): t1, h_fast, solver, J, forward, reverse, differences,
max_error, steps_simulated, steps_differentiated. docs/tuning.md, "Gradients you can
trust".
"""

from __future__ import annotations

from experiments import cli, records, runtime

ROWS = [(1.0, 0.05, "dopri5"), (3.0, 0.01, "dopri5"), (3.0, 0.05, "dopri5"),
        (3.0, 0.05, "stiff")]
STRAIN = [0.0, 0.0, 0.2, 1.0, 0.3, 0.0]


def _parse(argv=None):
    ap = cli.parser("experiments.gradient_check", __doc__,
                    quick="the stiff configuration alone (3 s, Dopri5, 50 ms periods)")
    ap.add_argument("--pieces", type=cli.positive_int, default=3,
                    help="pieces of the paper's arm (default %(default)s)")
    ap.add_argument("--kp", type=cli.positive, default=40.0, help="PD Kp (default %(default)s)")
    ap.add_argument("--kd", type=cli.positive, default=20.0, help="PD Kd (default %(default)s)")
    ap.add_argument("--step", type=cli.positive, default=1e-5,
                    help="central-difference step in log gain (default %(default)s)")
    return ap.parse_args(argv)


def _run(argv=None):
    a = _parse(argv)
    cli.check_writable(json_path=a.json)
    runtime.start_jax(a)
    import jax.numpy as jnp

    import soro_spt
    from soro_spt import measures
    from soro_spt.analysis import check_gradient
    from soro_spt.control import PDController, SetPoint

    arm = soro_spt.paper_arm(a.pieces)
    ref = SetPoint.uniform(a.pieces, STRAIN)

    def loop(t1, h, solver, mode):
        def run(theta):
            sol = soro_spt.simulate(arm, PDController(jnp.exp(theta["kp"]), jnp.exp(theta["kd"])),
                                    ref, t1=t1, h_fast=h, slow_every=1, throw=False,
                                    differentiation=mode,
                                    solver=soro_spt.stiff_solver() if solver == "stiff" else None)
            return sol, measures.cost(sol, ref, Q=1.0, R=0.01, r=1e-6)
        return run

    theta = {"kp": jnp.log(jnp.asarray(a.kp)), "kd": jnp.log(jnp.asarray(a.kd))}
    rows = []
    for t1, h, solver in (ROWS[2:3] if a.quick else ROWS):
        label = f"{t1:g} s, {solver}, h_fast {h:g}"
        with runtime.compiling(label):
            res = check_gradient({m: (lambda th, m=m: loop(t1, h, solver, m)(th)[1])
                                  for m in ("forward", "reverse")}, theta, step=a.step)
            steps = {m: float(jnp.mean(loop(t1, h, solver, m)(theta)[0].num_steps))
                     for m in (None, "forward")}
        rows.append(dict(t1=t1, h_fast=h, solver=solver, J=res.value,
                         forward=res.derivatives["forward"].tolist(),
                         reverse=res.derivatives["reverse"].tolist(),
                         differences=res.differences.tolist(), max_error=res.max_error,
                         steps_simulated=steps[None], steps_differentiated=steps["forward"]))
        print(res.report())
    print()
    print(cli.table(rows, [("t1", "t1 (s)"), ("h_fast", "h_fast (s)"), ("solver", "solver"),
                           ("J", "J"), ("max_error", "max rel. error"),
                           ("steps_simulated", "steps/period (simulated)"),
                           ("steps_differentiated", "steps/period (differentiated)")]))
    records.write_json(a.json, experiment="gradient_check",
                       command=records.command_line("experiments.gradient_check", argv),
                       config=dict(pieces=a.pieces, kp=a.kp, kd=a.kd, step=a.step,
                                   strain=STRAIN, gains=["kp", "kd"]), rows=rows)


def main(argv=None):
    return cli.main(_run, argv)


if __name__ == "__main__":
    main()
