"""Regulation with few bounded actuators: the paper's arm driven by tendons or chambers.

The plant is the paper's arm (under water, its weight and 10 N tip load) with 4 tendons
90 degrees apart per section, two sections (``soro_spt.tendon_arm``; ``--actuators
chambers``: 3 chambers per section), tensions >= 0. Targets the actuators can hold:
equilibria of seeded random admissible efforts (``--targets``, default 20) and tips of
other such equilibria (``--tip-targets``, default 5) reached back by inverse statics
(``soro_spt.efforts_for_tip``). Every controller runs from the unactuated equilibrium to
every target, efforts held at ``h_f`` (default 0.01 s; slow layer every 10), for
``--t1`` s (default 20), one compiled batch per controller and arm:

- ``lqr``: ActuatorLQR, a digital LQR of the sampled, actuated linearisation at each
  target (designed on the controller's model; ``--rho`` weighs the efforts);
- ``pid``: ActuatorPID, collocated PID on the tendon lengths + inverse statics;
- ``energy``: EnergyShaping, the same without integral action (Pustina et al. 2024);
- ``spt``, ``pd``, ``robust``: the full-force laws (the paper's gains; the robust
  regulator shaped at each target) through Allocated, the bounded least-squares
  allocation of their command.

    python -m experiments.tendon_arm --quick
    python -m experiments.tendon_arm --controller pid --pieces 6 --box
    python -m experiments.tendon_arm --target-efforts 10,0,30,0,5,5,0,20 --controller pid
    python -m experiments.tendon_arm --target-tip 0.5,1.8,0.1 --controller pid energy
    python -m experiments.tendon_arm --model young=0.2 --model offset_scale=-0.1

``--box``: the model-error box (E and viscosity +-20 %, density and tip load +-10 %,
tendon offsets +-10 %: the exact model, singles and the 32 corners) for every chosen
controller; ``--model KEY=VALUE``: one model member instead. Prints per controller and
member the targets reached (status 0, tip error <= 1 mm, settled) and the worst numbers;
JSON ``rows``: one per controller, target and member. The digital loop: ``--noise
Q_STD,QD_STD`` (``--noise-seed``) and ``--delay S`` (whole fast periods); the efforts
are bounded by the actuators (no ``--u-max``).
"""

from __future__ import annotations

import time

from experiments import cli, digital, paper, records, runtime

NAME = "tendon_arm"
ACTUATORS = ("tendons", "chambers")
CONTROLLERS = ("lqr", "pid", "energy", "spt", "pd", "robust")
FULL_FORCE = ("spt", "pd", "robust")
#: soro_spt.analysis.ACTUATED_PARAMETERS, spelled here so that checking the arguments
#: imports no JAX (tests/test_cli.py checks that they agree).
MODEL_KEYS = ("young", "viscosity", "density", "tip_force", "offset_scale")
QUICK_COST = "4 pieces, 3 reachable targets and 1 tip target, lqr and pid, 5 s"
PAPER_CONFIG = {6: paper.EXPERIMENT_1, 10: paper.EXPERIMENT_2}


def _vector(text, option):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise cli.CliError(f"{option} must be comma-separated numbers, got {text!r}") from None
    return values


def build_parser():
    ap = cli.parser(f"experiments.{NAME}", __doc__, quick=QUICK_COST)
    ap.add_argument("--actuators", choices=ACTUATORS, default="tendons")
    ap.add_argument("--controller", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    ap.add_argument("--pieces", nargs="+", type=cli.positive_int, default=[6, 10])
    ap.add_argument("--targets", type=cli.nonnegative_int, default=20,
                    help="reachable targets: equilibria of random admissible efforts")
    ap.add_argument("--tip-targets", type=cli.nonnegative_int, default=5)
    ap.add_argument("--target-efforts", default=None, metavar="A1,...,AM",
                    help="one target: the equilibrium of these efforts")
    ap.add_argument("--target-tip", default=None, metavar="X,Y,Z",
                    help="one target: the tip position (m, base frame)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t1", type=cli.positive, default=20.0)
    ap.add_argument("--h-fast", type=cli.positive, default=0.01)
    ap.add_argument("--slow-every", type=cli.positive_int, default=10)
    ap.add_argument("--rho", type=cli.positive, default=0.01,
                    help="lqr: the weight of the efforts in its cost (default %(default)s)")
    digital.add_digital(ap, u_max=False)  # the actuators bound the efforts
    ap.add_argument("--estimate", action="store_true", help="every law behind its state "
                    "estimate (soro_spt.analysis.estimated_controllers); needs --noise")
    ap.add_argument("--box", action="store_true", help="every member of the model-error box")
    ap.add_argument("--model", action="append", default=[], metavar="KEY=VALUE",
                    help="one model error (young, viscosity, density, tip_force, offset_scale)")
    return ap


def _check(args):
    if args.quick:
        args.pieces, args.targets, args.tip_targets, args.t1 = [4], 3, 1, 5.0
        if args.controller == list(CONTROLLERS):
            args.controller = ["lqr", "pid"]
    for n in args.pieces:
        if n < 2:
            raise cli.CliError(f"--pieces must be >= 2 (two sections of actuators), got {n}")
    cli.check_schedule(args.t1, args.h_fast, args.slow_every)
    args.errors = cli.key_values(args.model, "--model", allowed=MODEL_KEYS)
    if args.box and args.errors:
        raise cli.CliError("--box and --model exclude each other (the box has its members)")
    args.efforts = None if args.target_efforts is None else _vector(args.target_efforts,
                                                                    "--target-efforts")
    args.tip = None if args.target_tip is None else _vector(args.target_tip, "--target-tip")
    digital.check_digital(args, h_fast=args.h_fast, t1=args.t1)
    if args.estimate and not (args.noise and all(v > 0 for v in args.noise)):
        raise cli.CliError("--estimate designs the filter for the sensor's noise: give "
                           "--noise Q_STD,QD_STD (both > 0)")
    if args.tip is not None and len(args.tip) != 3:
        raise cli.CliError(f"--target-tip must be three numbers x,y,z, got {len(args.tip)}")
    if args.efforts is not None and any(a < 0 for a in args.efforts):
        raise cli.CliError(f"--target-efforts must be >= 0 (tensions and pressures only pull "
                           f"or inflate), got {args.efforts}")


def _plant(kind, n):
    import soro_spt

    return soro_spt.tendon_arm(n) if kind == "tendons" else soro_spt.chamber_arm(n)


def _targets(arm, act, args):
    """``(names, q targets (k, 6N))``; the tip targets inverse statics missed, printed."""
    from soro_spt.analysis import actuated_targets

    names, targets, skipped = actuated_targets(
        arm, act, efforts=args.efforts, tip=args.tip, count=args.targets,
        tip_count=args.tip_targets, seed=args.seed, progress=runtime.compiling,
        labels=dict(efforts="--target-efforts", tip="--target-tip", count="--targets",
                    tip_count="--tip-targets"))
    for k, miss in skipped:
        print(f"  tip target {k}: inverse statics missed it by {miss:.3g} m; skipped")
    return names, targets


def _members(args):
    from soro_spt.analysis import ACTUATED_BOX, ACTUATED_PARAMETERS, box_members

    if args.box:
        return box_members(ACTUATED_BOX, parameters=ACTUATED_PARAMETERS)
    return [("nominal" if not args.errors else
             ",".join(f"{k}={v:g}" for k, v in args.errors.items()), dict(args.errors))]


def run(args):
    _check(args)
    cli.check_writable(json_path=args.json, folders=() if args.no_figures else (args.out,))
    runtime.start_jax(args)
    import numpy as np

    import soro_spt
    from soro_spt.analysis import actuated as A
    from soro_spt.analysis import estimated_controllers

    rows, figures = [], []
    loop_kw = digital.digital_kwargs(args)
    members = _members(args)  # the box's names checked before anything compiles
    for n in args.pieces:
        arm, act = _plant(args.actuators, n)
        names, targets = _targets(arm, act, args)
        config = PAPER_CONFIG.get(n, paper.EXPERIMENT_1)  # the full-force laws' gains
        partition = soro_spt.Partition.proximal(n, min(config["fast"], n - 1))
        q0 = soro_spt.equilibrium(arm)
        print(f"\n{n} pieces, {act.size} {args.actuators}, {len(names)} targets, "
              f"{args.t1:g} s, efforts held at {args.h_fast:g} s")
        for member, errors in members:
            model, model_act = A.actuated_model(n, act, errors) if errors else (None, None)
            controllers = A.actuated_controllers(
                arm, act, args.controller, targets, partition=partition, h_fast=args.h_fast,
                rho=args.rho, defaults=dict(kp=config["kp"], kd=config["kd"]), model=model,
                model_actuation=model_act)
            if args.estimate:
                controllers = estimated_controllers(
                    controllers, targets, arm if model is None else model, h_fast=args.h_fast,
                    q_std=args.noise[0], qd_std=args.noise[1], delay=args.delay)
            for cname, ctrl in controllers.items():
                t = time.perf_counter()
                with runtime.compiling(f"{cname} on {member}"):
                    out, qs, us = A.actuated_batch(
                        arm, act, ctrl, targets, t1=args.t1, h_fast=args.h_fast,
                        slow_every=args.slow_every, q0=q0, model=model,
                        model_actuation=model_act, floor=digital.settling_floor(args),
                        **loop_kw)
                wall = time.perf_counter() - t
                for k, name in enumerate(names):
                    rows.append(dict(pieces=n, controller=cname, target=name, parameter=member,
                                     errors=errors, wall_time=wall,
                                     **records.clean({key: v[k] for key, v in out.items()})))
                _write(args, rows)
                ok = [r for r in rows[-len(names):] if A.target_reached(r)]
                worst = max((r["tip_error"] if r["tip_error"] is not None else np.inf)
                            for r in rows[-len(names):])
                print(f"  {cname:>7} {member:>24}: {len(ok)}/{len(names)} reached "
                      f"(tip <= {A.TIP_LIMIT * 1e3:g} mm, settled), worst tip error "
                      f"{cli.fmt(worst)} m, min effort {cli.fmt(float(np.min(out['min_effort'])))}"
                      f", saturated {cli.fmt(float(np.max(out['saturated_fraction'])))} "
                      f"({wall:.0f} s)")
                if not args.no_figures and member == members[0][0]:
                    figures += _figures(args, arm, act, n, cname, names, targets, qs, us)
        if not args.no_figures:
            from soro_spt import plotting

            tips, rest, target_tips = A.workspace_tips(arm, act, targets, seed=args.seed + 7)
            figures.append(plotting.reachable_workspace(
                arm, tips, rest, target_tips, f"{args.out}/{n}_workspace.png",
                title=f"{n} pieces, {act.size} {args.actuators}"))
    if not args.no_figures and args.box:
        from soro_spt import plotting

        figures.append(plotting.box_outcomes(rows, f"{args.out}/box_outcomes.png"))
    _write(args, rows)
    for f in figures:
        print(f"wrote {f}")


def _write(args, rows):
    """The JSON so far (written after every batch: an interrupted run keeps its rows)."""
    records.write_json(args.json, experiment=NAME, command=records.command_line(
        f"experiments.{NAME}", args.argv), config=dict(
            actuators=args.actuators, pieces=args.pieces, t1=args.t1, h_fast=args.h_fast,
            slow_every=args.slow_every, seed=args.seed, box=args.box, errors=args.errors,
            rho=args.rho, estimate=args.estimate, **digital.digital_config(args)),
        rows=rows, units=dict(tip_error="m", peak_effort="N or Pa", min_effort="N or Pa",
                              peak_clip="N or Pa", saturated_fraction="1 (share of samples)"))


def _figures(args, arm, act, n, cname, names, targets, qs, us):
    import numpy as np

    import soro_spt
    from soro_spt import plotting

    ts = args.h_fast * np.arange(qs.shape[1])
    return [plotting.run_snapshots(arm, ts, qs[0], f"{args.out}/{n}_{cname}_snapshots.png",
                                   times=(0.0, 1.0, 2.0, 5.0, 10.0),
                                   reference=soro_spt.SetPoint(targets[0]),
                                   title=f"{cname}: to {names[0]}"),
            plotting.effort_histories(ts, us[0], act.names, act.lower, act.upper,
                                      f"{args.out}/{n}_{cname}_efforts.png",
                                      title=f"{cname}: efforts to {names[0]}")]


def _main(argv):
    args = build_parser().parse_args(argv)
    args.argv = argv
    run(args)


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
