r"""Robustness maps: every controller with a wrong model of the arm, torque held.

    python -m experiments.robustness --quick
    python -m experiments.robustness --controllers spt pd --json out/robustness/robustness.json

The plant is experiment 1's arm (``paper_arm(6)``, 4 fast / 2 slow pieces, its set
point and gains; experiments/paper.py) on the full plant. Each member gives the
controller a model of the arm, ``paper_arm(6, young=110e3 (1 + d), ...)``, with one
parameter off by the relative error ``d`` (Young's modulus ``young``, ``viscosity``,
``density``, tip load ``tip_force`` = (0, 10 (1 + d), 0) N; -20 % .. +20 %) and the
others exact, and the 16 corners of the box (Young's modulus and viscosity +-20 %,
density and tip load +-10 %). The torque written at each fast sample is held until
the next (``hold="torque"``, what a digital controller on a robot does) at the
default rates, ``h_f`` = 0.01 s and ``h_s`` = 10 ``h_f``; 20 s simulated.

Each parameter is one batched sweep (soro_spt.sweep: every member's model is a
vmapped leaf), one compilation per controller, finished chunks written to
--out/sweeps/<controller>/<parameter> and reused by a re-run with the same settings.

Rows (--json): controller, parameter ("young", "viscosity", "density", "tip_force" or
"corner"), errors (the relative errors of the member's model), status (0 ok, else the
simulator's failure code), final_error, settling_time (2 % band, at least 2 s inside
before the end; null if never), peak_torque (max |u| over the run), failure_time,
steps. Figures: --out/robustness.png (final error and settling time against each
parameter's error, one curve per controller; failures as crosses at the top) and
--out/corners.png. Docs: docs/controllers.md, "Robustness maps".
"""

from __future__ import annotations

import argparse
import inspect
import math
import os
import time

from experiments import cli, paper, records

CONFIG = paper.EXPERIMENT_1
PARAMETERS = ("young", "viscosity", "density", "tip_force")
LABELS = {"young": "Young's modulus", "viscosity": "viscosity", "density": "density",
          "tip_force": "tip load"}
#: Half-widths of the corner box (relative errors).
CORNERS = dict(young=0.2, viscosity=0.2, density=0.1, tip_force=0.1)
SPAN = 0.2
#: The sweep of the exact model and the corners.
EXACT_AND_CORNERS = "exact_and_corners"
FULL = dict(values=17, t1=20.0, corners=True)
QUICK = dict(values=3, t1=4.0, corners=False)
#: The experiments' settling rule (experiments.records).
BAND, MIN_DWELL = records.SETTLING_BAND, records.SETTLING_MIN_DWELL
QUICK_COST = ("3 values per parameter (-20, 0, +20 %%), no corners, 4 s simulated instead "
              "of 20 s: 9 members per controller. Measured on a quiet 2-core CPU: 79 s from "
              "an empty compilation cache (each of the four controllers compiles its "
              "batched loop, 11-14 s, then runs its members for 4-8 s), 45 s from a warm "
              "one; a re-run with the same --out loads the finished chunks")


def _takes_model(name: str) -> bool:
    from experiments import controllers

    maker = controllers.CONTROLLERS[name]
    return "model" in inspect.signature(maker).parameters


def controller_for(name: str, config: dict, partition, model, **gains):
    """``experiments.controllers`` by name with ``gains``; a maker that designs its gains
    on a model (``model=``) designs them on the controller's (wrong) model."""
    from experiments import controllers

    extra = dict(model=model) if _takes_model(name) else {}
    return controllers.make(name, config, partition, **extra, **gains)


def member_function(name: str, config: dict, plant, partition, reference, *, t1, h_fast,
                    slow_every, max_steps):
    """``{parameter: relative error} -> metrics`` of one torque-held run (pure JAX,
    never raises)."""
    import jax.numpy as jnp

    import soro_spt
    from soro_spt.analysis import metrics, model_arm

    def run(p):
        model = model_arm(config["pieces"], p)
        ctrl = controller_for(name, config, partition, model)
        sol = soro_spt.simulate(plant, ctrl, reference, t1=t1, h_fast=h_fast,
                                slow_every=slow_every, hold="torque", model=model,
                                max_steps=max_steps, throw=False)
        m = metrics(sol, reference, BAND, MIN_DWELL)
        return dict(m, status=sol.status, failure_time=sol.failure_time,
                    steps=jnp.sum(sol.num_steps),
                    max_steps_per_period=jnp.max(sol.num_steps))

    return run


def errors_axis(values: int):
    """The relative errors of each parameter: ``values`` points from -20 % to +20 %."""
    import numpy as np

    return np.round(np.linspace(-SPAN, SPAN, values), 12) + 0.0  # + 0.0: no -0.0


def parameter_sets(values: int, corners: bool = True):
    """``{name: params}``: one batch per parameter (:func:`errors_axis` except 0, the
    others 0) and :data:`EXACT_AND_CORNERS`: the exact model (all 0, first) and the 16
    corners of the box (:data:`CORNERS`). The exact-model run is shared by every
    parameter's curve."""
    import numpy as np

    from soro_spt.sweep import grid

    d = errors_axis(values)
    d = d[d != 0.0]
    sets = {}
    for p in PARAMETERS:
        if d.size:
            sets[p] = {q: (d if q == p else np.zeros_like(d)) for q in PARAMETERS}
    box = grid(**{p: [-CORNERS[p], CORNERS[p]] for p in PARAMETERS}) if corners else {}
    sets[EXACT_AND_CORNERS] = {p: np.concatenate([[0.0], box.get(p, [])]) for p in PARAMETERS}
    return sets


def chunk_size(sizes, devices: int) -> int:
    """Members per chunk, a multiple of ``devices`` (at most 4 per device) that pads the
    fewest members over sweeps of ``sizes`` members (all sweeps of a controller share
    one compiled chunk shape); ties go to the larger chunk."""
    best = None
    for c in range(devices, 4 * devices + 1, devices):
        padded = sum(-(-n // c) * c for n in sizes)
        if best is None or padded <= best[0]:
            best = (padded, c)
    return best[1]


def _controller_fingerprint(ctrl) -> str:
    """A digest of a controller's structure and array values (part of the sweep's
    identity: a changed controller is a new sweep, never a stale resume)."""
    import hashlib

    import equinox as eqx
    import jax
    import numpy as np

    leaves, treedef = jax.tree_util.tree_flatten(eqx.filter(ctrl, eqx.is_array))
    h = hashlib.sha256(str(treedef).encode())
    for x in leaves:
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------- command line

def _parse(argv):
    from experiments import controllers

    ap = cli.parser("experiments.robustness", __doc__, quick=QUICK_COST)
    names = sorted(controllers.CONTROLLERS)
    ap.add_argument("--controllers", nargs="+", choices=names, default=None, metavar="NAME",
                    help=f"controllers (default all: {' '.join(names)})")
    ap.add_argument("--values", type=cli.positive_int, default=None,
                    help="relative errors per parameter, -20 %% .. +20 %% (default 17; "
                         "--quick 3)")
    ap.add_argument("--corners", action=argparse.BooleanOptionalAction, default=None,
                    help="the 16 corners of the box (default: yes; --quick: no)")
    ap.add_argument("--t1", type=cli.positive, default=None, metavar="S",
                    help="horizon, s (default 20; --quick 4)")
    ap.add_argument("--max-steps", type=cli.positive_int, default=1024,
                    help="integrator steps per fast period; a period that needs more "
                         "counts as a failure (default %(default)s: steps under 1e-5 s "
                         "where a regulated run takes 1-30 per period)")
    ap.add_argument("--chunk-size", type=cli.positive_int, default=None,
                    help="members per chunk (default: the fewest padded members)")
    ap.add_argument("--layout", choices=("auto", "vmap", "map"), default="auto",
                    help="batch layout of soro_spt.sweep (default auto: map on CPUs)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    base = QUICK if a.quick else FULL
    a.controllers = list(dict.fromkeys(a.controllers or names))
    a.values = base["values"] if a.values is None else a.values
    a.t1 = base["t1"] if a.t1 is None else a.t1
    a.corners = base["corners"] if a.corners is None else a.corners
    cli.check_schedule(a.t1, CONFIG["h_fast"], CONFIG["slow_every"])
    return a


def main(argv=None):
    return cli.main(_main, argv)


def _main(argv):
    a = _parse(argv)
    cli.check_writable(json_path=a.json, folders=(a.out,))
    jax = cli.start_jax(a, host_devices=os.cpu_count())

    from soro_spt.sweep import batch_size, sweep

    cfg = CONFIG
    plant, partition, reference = paper.setup(cfg)
    sets = parameter_sets(a.values, corners=a.corners)
    devices = len(jax.devices())
    chunk = a.chunk_size or chunk_size([batch_size(s) for s in sets.values()], devices)
    settings = dict(arm="paper", pieces=cfg["pieces"], fast=cfg["fast"], kp=cfg["kp"],
                    kd=cfg["kd"], strain=list(cfg["strain"]), t1=a.t1, h_fast=cfg["h_fast"],
                    slow_every=cfg["slow_every"], hold="torque", plant="full",
                    max_steps=a.max_steps, band=BAND, min_dwell=MIN_DWELL,
                    nominal=dict(young=110e3, viscosity=3e3, density=2000.0, tip_force=10.0),
                    span=SPAN, corners=CORNERS)
    from soro_spt.analysis import model_arm

    rows, timings = [], {}
    t_all = time.perf_counter()
    for name in a.controllers:
        exact = model_arm(cfg["pieces"], dict.fromkeys(PARAMETERS, 0.0))
        nominal_ctrl = controller_for(name, cfg, partition, exact)
        fn = member_function(name, cfg, plant, partition, reference, t1=a.t1,
                             h_fast=cfg["h_fast"], slow_every=cfg["slow_every"],
                             max_steps=a.max_steps)
        meta = dict(settings, controller=name, controller_type=type(nominal_ctrl).__name__,
                    controller_digest=_controller_fingerprint(nominal_ctrl),
                    designed_on_model=_takes_model(name))
        t0 = time.perf_counter()
        print(f"{name}: {sum(batch_size(s) for s in sets.values())} members in "
              f"{len(sets)} sweeps (the first chunk compiles the batched loop)", flush=True)
        info = {}
        for pname, params in sets.items():
            res = sweep(fn, params, out_dir=os.path.join(a.out, "sweeps", name, pname),
                        chunk_size=chunk, metadata=dict(meta, parameter=pname),
                        progress=not a.no_progress, layout=a.layout)
            info[pname] = {k: res.info[k] for k in ("wall_time", "computed_members",
                                                    "loaded_members", "layout", "chunk_size")}
            for i in range(batch_size(params)):
                errors = {p: float(params[p][i]) for p in PARAMETERS}
                exact = not any(errors.values())
                label = pname if pname in PARAMETERS else "corner"
                for label in (PARAMETERS if exact else (label,)):
                    rows.append(dict(
                        controller=name, parameter=label, errors=errors,
                        status=int(res["status"][i]), final_error=res["final_error"][i],
                        settling_time=res["settling_time"][i],
                        peak_torque=res["peak_torque"][i], failure_time=res["failure_time"][i],
                        steps=int(res["steps"][i]),
                        max_steps_per_period=int(res["max_steps_per_period"][i])))
        timings[name] = dict(wall_time=time.perf_counter() - t0, sweeps=info)
        print(f"{name}: {cli.fmt(timings[name]['wall_time'])} s", flush=True)
    wall = time.perf_counter() - t_all
    rows = records.clean(rows)
    summary = summarise(rows)
    print(cli.table(summary, [("controller", "ctrl"), ("parameter", "parameter"),
                              ("members", "members"), ("failed", "failed"),
                              ("settled", "settled"), ("final_lo", "final error at -"),
                              ("final_0", "at 0"), ("final_hi", "at +"),
                              ("worst", "worst (ok runs)"), ("peak", "peak |u|")]))
    print(f"'-': failed run (or never settled); -/+: the most negative / positive error of the "
          f"parameter (corners: all -, all +). {devices} devices, wall time {cli.fmt(wall)} s")
    figs = []
    if not a.no_figures:
        figs = figures(rows, a.out, settings)
        print("figures:", ", ".join(figs))
    records.write_json(
        a.json, experiment="robustness",
        command=records.command_line("experiments.robustness", argv),
        config=dict(settings, controllers=a.controllers, values=a.values,
                    corners_included=a.corners, chunk_size=chunk, layout=a.layout),
        units={"errors": "1 (relative error of the controller's model)",
               "failure_time": "s (simulated; start of the failing period)",
               "steps": "integrator steps over the run"},
        rows=rows, summary=summary, devices=[str(d) for d in jax.devices()], wall_time=wall,
        timings=timings, figures=figs)
    if a.json:
        print("json:", a.json)
    return rows


def _key(row):
    return tuple(row["errors"][p] for p in PARAMETERS)


def summarise(rows):
    """Per controller and parameter: members, failures, settled runs, the final error at
    the extremes and at 0, the worst final error among the runs that did not fail."""
    out = []
    groups = {}
    for r in rows:
        groups.setdefault((r["controller"], r["parameter"]), []).append(r)
    for (c, p), rs in groups.items():
        if p == "corner":
            total = [sum(r["errors"].values()) for r in rs]
            lo, hi, zero = rs[total.index(min(total))], rs[total.index(max(total))], None
        else:
            rs = sorted(rs, key=lambda r: r["errors"][p])
            lo, hi = rs[0], rs[-1]
            zero = next((r for r in rs if r["errors"][p] == 0.0), None)
        ok = [r["final_error"] for r in rs if r["status"] == 0 and r["final_error"] is not None]
        out.append(dict(controller=c, parameter=p, members=len(rs),
                        failed=sum(r["status"] != 0 for r in rs),
                        settled=sum(r["settling_time"] is not None for r in rs),
                        final_lo=lo["final_error"], final_hi=hi["final_error"],
                        final_0=None if zero is None else zero["final_error"],
                        worst=max(ok) if ok else None,
                        peak=max((r["peak_torque"] for r in rs if r["status"] == 0
                                  and r["peak_torque"] is not None), default=None)))
    return out


def _corner_label(errors):
    sign = {True: "+", False: "-"}
    short = {"young": "E", "viscosity": "Y", "density": "\u03c1", "tip_force": "F"}
    return " ".join(f"{short[p]}{sign[errors[p] > 0]}" for p in PARAMETERS)


def figures(rows, out, settings):
    """``robustness.png`` (final error and settling time against each parameter's error)
    and ``corners.png`` (the same measures at the corners of the box)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.transforms as mtransforms
    import numpy as np
    from matplotlib.lines import Line2D

    from soro_spt import plotting

    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    colors = dict(zip(controllers, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    markers = dict(zip(controllers, "osDPhv<>"))
    # the row near the top of each panel where a controller's failures are marked
    lane = {c: 0.96 - 0.055 * i for i, c in enumerate(controllers)}
    params = [p for p in PARAMETERS if any(r["parameter"] == p for r in rows)]
    measures_ = (("final_error", "final strain error at t1 (rad/m or 1)"),
                 ("settling_time", "settling time (s)"))
    title = (f"Controller's model wrong, plant exact: experiment 1 (6 pieces, 4 fast / 2 slow), "
             f"torque held, h_f = {settings['h_fast']:g} s, h_s = "
             f"{settings['slow_every'] * settings['h_fast']:g} s, {settings['t1']:g} s simulated")
    keys = [Line2D([], [], ls="-", marker=markers[c], color=colors[c], ms=5, label=c.upper())
            for c in controllers]
    keys += [Line2D([], [], ls="", marker="x", color="k", ms=6, mew=1.6,
                    label="failed (integrator stopped)"),
             Line2D([], [], ls="", marker="^", color="k", mfc="none", ms=5,
                    label=f"ran to t1, never settled ({settings['band']:.0%} band, "
                          f">= {settings['min_dwell']:g} s inside)")]

    def plot(ax, xs, rs, key, c, connect):
        top = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
        ys = np.array([r[key] if r["status"] == 0 and r[key] is not None else np.nan
                       for r in rs], float)
        xs = np.asarray(xs, float)
        if connect:  # a line only between neighbouring runs that did not fail
            ax.plot(xs, ys, "-", color=colors[c], lw=1.2)
        ax.plot(xs, ys, markers[c], color=colors[c], ms=4.5, ls="")
        failed = [x for x, r in zip(xs, rs) if r["status"] != 0]
        never = [x for x, r in zip(xs, rs) if r["status"] == 0 and r[key] is None]
        for where, style in ((failed, dict(marker="x", ms=6, mew=1.6)),
                             (never, dict(marker="^", ms=5, mfc="none"))):
            if where:  # (an empty unclipped line would upset the constrained layout)
                line, = ax.plot(where, [lane[c]] * len(where), ls="", color=colors[c],
                                transform=top, clip_on=False, **style)
                line.set_in_layout(False)

    def finish(axes_row, key, label, values):
        axes_row[0].set_ylabel(label)
        for ax in axes_row:
            ax.set_yscale("log")
            ax.grid(True, which="major", alpha=0.3)
        _log_limits(axes_row, values, len(controllers))
        if not any(v is not None for v in values):
            for ax in axes_row:
                ax.text(0.5, 0.4, "no run settled within t1" if key == "settling_time"
                        else "every run failed", transform=ax.transAxes, ha="center",
                        va="center", color="0.4", fontsize=9)

    paths = []
    if params:
        fig, axes = plt.subplots(2, len(params), figsize=(3.7 * len(params) + 0.4, 7.0),
                                 squeeze=False, layout="constrained", sharey="row")
        for j, p in enumerate(params):
            for c in controllers:
                rs = sorted((r for r in rows if r["controller"] == c and r["parameter"] == p),
                            key=lambda r: r["errors"][p])
                xs = [100 * r["errors"][p] for r in rs]
                for i, (key, _) in enumerate(measures_):
                    plot(axes[i, j], xs, rs, key, c, connect=True)
            axes[1, j].set_xlabel(f"{LABELS[p]}: model error (%)")
            axes[0, j].set_title(LABELS[p])
            for ax in axes[:, j]:
                ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
        for i, (key, label) in enumerate(measures_):
            finish(axes[i], key, label,
                   [r[key] for r in rows if r["parameter"] in params and r["status"] == 0])
        fig.legend(handles=keys, loc="outside lower center", ncol=min(len(keys), 3), fontsize=8,
                   frameon=False)
        fig.suptitle(title, fontsize=9.5)
        paths.append(plotting.save_figure(fig, os.path.join(out, "robustness.png")))

    corner_rows = [r for r in rows if r["parameter"] == "corner"]
    if corner_rows:
        order = sorted({_key(r) for r in corner_rows})
        labels = [_corner_label(dict(zip(PARAMETERS, k))) for k in order]
        fig, axes = plt.subplots(2, 1, figsize=(10.5, 7.0), squeeze=False, layout="constrained",
                                 sharex=True)
        dodge = {c: 0.14 * (i - (len(controllers) - 1) / 2) for i, c in enumerate(controllers)}
        for c in controllers:
            rs = {_key(r): r for r in corner_rows if r["controller"] == c}
            xs = [i + dodge[c] for i, k in enumerate(order) if k in rs]
            sel = [rs[k] for k in order if k in rs]
            for i, (key, _) in enumerate(measures_):
                plot(axes[i, 0], xs, sel, key, c, connect=False)
        for i, (key, label) in enumerate(measures_):
            finish(axes[i], key, label, [r[key] for r in corner_rows if r["status"] == 0])
        for k in range(len(order) - 1):
            for ax in axes[:, 0]:
                ax.axvline(k + 0.5, color="0.85", lw=0.6)
        axes[1, 0].set_xticks(range(len(order)), labels, rotation=45, ha="right", fontsize=8)
        axes[1, 0].set_xlim(-0.6, len(order) - 0.4)
        axes[1, 0].set_xlabel(f"corner of the box: Young's modulus E and viscosity Y "
                              f"+-{CORNERS['young']:.0%}, density \u03c1 and tip load F "
                              f"+-{CORNERS['density']:.0%}")
        fig.legend(handles=keys, loc="outside lower center", ncol=min(len(keys), 3), fontsize=8,
                   frameon=False)
        fig.suptitle("Corners of the model-error box\n" + title, fontsize=9.5)
        paths.append(plotting.save_figure(fig, os.path.join(out, "corners.png")))
    return paths


def _log_limits(axes, values, lanes):
    """Shared log limits leaving the top of each panel to the failure marks (one lane
    per controller, on a grey band)."""
    import matplotlib.patches as mpatches
    import matplotlib.ticker as mticker
    import numpy as np

    v = [x for x in values if x is not None and x > 0 and math.isfinite(x)]
    lo, hi = (min(v), max(v)) if v else (0.3, 3.0)
    lo, hi = lo / 2.5, hi * 2.5
    free = 1.0 - 0.055 * lanes - 0.06  # fraction of the height left to the data
    top = lo * 10 ** (np.log10(hi / lo) / free)
    decades = [10.0 ** k for k in range(int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi))) + 1)
               if lo <= 10.0 ** k <= hi]
    for ax in axes:
        ax.set_ylim(lo, top)
        if decades:  # no tick labels in the band of the failure marks
            ax.yaxis.set_major_locator(mticker.FixedLocator(decades))
        ax.yaxis.set_minor_locator(mticker.NullLocator())
        ax.add_patch(mpatches.Rectangle((0.0, free + 0.02), 1.0, 1.0, transform=ax.transAxes,
                                        color="0.94", zorder=0, in_layout=False))


if __name__ == "__main__":
    main()
