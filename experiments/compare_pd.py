"""Table 1 of the paper: time to steady state, two-rate SPT against single-layer PD.

Rows (pieces: total / fast / slow): 6 / 4 / 2, 8 / 5 / 3, 10 / 7 / 3 on the paper arm
(experiments.paper: 2 m, 10 N tip load, xi^d = [0, 0, 0, 1, 0.5, 0] on every piece,
from the straight rod at rest). Settling: the error max_i |q_i - q^d_i| stays inside
2 % of its initial value to the end of the run, for at least 2 s (SPT) or one period
of PD's slowest mode.

Default: the paper's settings. Both controllers with Kp = 5, Kd = 0.5 (experiment 1's
gains; the paper gives none for Table 1's PD). SPT: the composite backstepping law at
h_f = 0.01 s, h_s = 0.1 s with its targets held, 10 s, Dopri5 (the inverted plant is
a double integrator: one step per period). PD: the compensated law, continuous, over
--pd-horizon (10 s); it settles on a scale of minutes, so its settling time is
extrapolated from the loop linearised at the target and its wall time from the
measured cost per simulated second (both marked "extrapolated").

--full: PD simulated until it settles (chunks of --pd-horizon, each continuing from
where the last ended: one compiled program), with the stiff solver by default.

--fair: also a fair Table 1 beside the paper's: every controller of
experiments.controllers has its gains tuned by soro_spt.tune (Adam on log gains, the
cost soro_spt.tune.DEFAULT_COST_WEIGHTS over 10 s, --fair-steps steps from the
initial gains in INITIAL_GAINS), all with the same rates (h_f = 0.01 s, h_s = 0.1 s),
the same hold (the law re-formed at the current state between samples) and the same
actuator bound (saturation |u_i| <= u_max in the simulation; u_max = the larger peak
force of the two paper-gain controllers on that arm), then simulated until they
settle (no extrapolation). The gradients are forward mode (--fair-mode forward, the
default: one tangent per gain, a third of reverse mode's compilation; --fair-mode
reverse for the other). Cost: tens of seconds to a few minutes of compilation per
controller and arm size on a 2-core CPU (a cold compilation cache), then seconds to a
minute per Adam step (stiff controllers more); use --pieces to pick arm sizes.

Wall time to steady state: the compiled run's wall time (compilation reported
apart) up to the settling time (within a run, by the share of integrator steps
before it). Prints the table, writes Markdown (--markdown, default next to --json,
else DIR/table.md), JSON (--json, experiments.records) and figures (DIR).
"""

from __future__ import annotations

import os
import time

from experiments import cli, controllers, paper, records

CONFIGS = paper.TABLE_1
#: The rows run by default (the whole table: --pieces 6 8 10).
DEFAULT_PIECES = (6,)
PAPER = paper.PAPER_TABLE_1_TIMES
#: The paper's times as printed (its Table 1: minutes for SPT, hours for PD).
PAPER_PRINTED = {(6, 4, 2): ("18.01 min", "51.46 h"), (8, 5, 3): ("30.87 min", "68.29 h"),
                 (10, 7, 3): ("32.39 min", "107.43 h")}
KP, KD = paper.EXPERIMENT_1["kp"], paper.EXPERIMENT_1["kd"]
STRAIN = paper.EXPERIMENT_1["strain"]
#: SPT: the paper's rates, 10 s. PD: continuous law, recorded every dt.
SPT = dict(t1=10.0, h_fast=paper.EXPERIMENT_1["h_fast"], slow_every=paper.EXPERIMENT_1["slow_every"])
PD = dict(t1=10.0, dt=0.25)
QUICK_SPT = SPT
QUICK_PD = dict(t1=2.0, dt=0.05)
TOLERANCES = dict(rtol=1e-6, atol=1e-8)
#: Simulated-time cap of a run continued until it settles (s).
CAP = 2000.0
#: --fair: horizon of the tuning cost, rates, Adam settings.
FAIR = dict(t1=10.0, h_fast=0.01, slow_every=10)
FAIR_STEPS = 4
FAIR_LEARNING_RATE = 0.2
#: Integrator steps per fast period in the fair table (also the size of the
#: reverse-mode checkpointing): SPT/CT need one; the stiff solver 7-30 on PD's paper
#: gains and up to 67 in the first 10 ms of high-gain PD (Kp = Kd = 50: the step
#: transient), hence 256; Dopri5 on a stiff loop hundreds.
FAIR_MAX_STEPS = {"spt": 16, "stiff": 256, "dopri5": 4096}
#: --fair: initial gains and the gains tuned, per controller name (a controller of
#: experiments.controllers that is not listed starts from the paper's kp, kd).
INITIAL_GAINS = {"spt": {"kp": KP, "kd": KD, "tau": 1.0}, "pd": {"kp": 50.0, "kd": 50.0}}
SOLVERS = ("dopri5", "stiff")
#: The controllers of --fair (experiments.controllers' names).
FAIR_CONTROLLERS = tuple(controllers.CONTROLLERS)


# ---------------------------------------------------------------- compiled runs

def _solver(name):
    import diffrax

    import soro_spt

    return soro_spt.stiff_solver() if name == "stiff" else diffrax.Dopri5()


def run_chunk(label, arm, ctrl, ref, settings, q0=None, qd0=None, held0=None, u_max=None):
    """``(Solution, compile_s, run_s)`` of ``soro_spt.simulate`` (``throw=False``) with
    the static ``settings``; one compiled program per controller structure, arm shape
    and settings, reused for every gain value, initial state, held value and bound.

    ``held0`` ``None``: zeros in the structure of ``ctrl.init`` (the controller
    protocol replaces its values at the first sample), so that a run continued from
    another's end uses the same program. ``u_max`` ``None``: an infinite bound (the
    same program as a bounded run).
    """
    import jax
    import jax.numpy as jnp

    import soro_spt
    from soro_spt.arm import rest_strain
    from soro_spt.terms import ModelTerms

    q0 = rest_strain(arm) if q0 is None else q0
    qd0 = jnp.zeros(arm.dof) if qd0 is None else qd0
    if held0 is None:
        shapes = jax.eval_shape(lambda c, a, q, v: c.init(ModelTerms(a, q, v), 0.0, q, v,
                                                          ref(0.0)), ctrl, arm, q0, qd0)
        held0 = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
    u_max = jnp.asarray(jnp.inf if u_max is None else u_max, float)

    def go(arm, ctrl, ref, q0, qd0, held0, u_max):
        return soro_spt.simulate(arm, ctrl, ref, throw=False, q0=q0, qd0=qd0, held0=held0,
                                 u_max=u_max, **settings)

    key = ("compare_pd", tuple(sorted((k, repr(v)) for k, v in settings.items())))
    return cli.compiled_run(go, arm, ctrl, ref, q0, qd0, held0, u_max, key=key, what=label)


class Trajectory:
    """Runs of one closed loop joined end to end, with the wall time of each."""

    def __init__(self):
        self.parts, self.walls, self.compile_time = [], [], 0.0

    def add(self, sol, compile_time, wall):
        self.parts.append(sol)
        self.walls.append(wall)
        self.compile_time += compile_time

    def _cat(self, name, drop_first):
        import numpy as np

        xs = [np.asarray(getattr(s, name)) for s in self.parts]
        if drop_first:
            xs = [xs[0]] + [x[1:] for x in xs[1:]]
        return np.concatenate(xs)

    @property
    def ts(self):
        import numpy as np

        out, offset = [], 0.0
        for i, s in enumerate(self.parts):
            t = np.asarray(s.ts) + offset
            out.append(t if i == 0 else t[1:])
            offset = float(t[-1])
        return np.concatenate(out)

    q = property(lambda self: self._cat("q", True))
    qd = property(lambda self: self._cat("qd", True))
    u = property(lambda self: self._cat("u", False))
    num_steps = property(lambda self: self._cat("num_steps", False))
    status = property(lambda self: max(int(s.status) for s in self.parts))
    run_time = property(lambda self: float(sum(self.walls)))

    def view(self):
        """The joined arrays as an object :mod:`soro_spt.measures` reads."""
        import types

        import jax.numpy as jnp

        return types.SimpleNamespace(ts=jnp.asarray(self.ts), q=jnp.asarray(self.q),
                                     qd=jnp.asarray(self.qd), u=jnp.asarray(self.u),
                                     status=jnp.asarray(self.status))

    def wall_to(self, t):
        """Wall time spent before simulated time ``t``: the runs before it, and of the
        run containing it the share of its dynamics evaluations before ``t``
        (``records.evaluation_weights``)."""
        import numpy as np

        if t is None:
            return None
        total, offset = 0.0, 0.0
        for s, wall in zip(self.parts, self.walls):
            ts = np.asarray(s.ts)
            if ts[-1] + offset <= t + 1e-9:
                total += wall
            else:
                w = records.evaluation_weights(s)
                return total + wall * float(w[ts[:-1] + offset < t - 1e-9].sum() / w.sum())
            offset += float(ts[-1])
        return total

    def steps_to(self, t):
        steps = self.num_steps
        return int(steps.sum() if t is None else steps[self.ts[:-1] < t - 1e-9].sum())


def _settled_at(traj, ref):
    """Settling time of the joined run under the experiments' band, without a dwell
    (``None``: outside at the end), computed in NumPy (the arrays grow per run)."""
    import numpy as np

    q, ts = traj.q, traj.ts
    q_d = np.asarray(ref(0.0)[0])
    err = np.abs(q - q_d).max(-1)
    threshold = records.SETTLING_BAND * np.abs(q_d - q[0]).max()
    outside = np.flatnonzero(err > threshold)
    if outside.size and outside[-1] == err.size - 1:
        return None
    return float(ts[0 if not outside.size else outside[-1] + 1])


def simulate_until_settled(label, arm, ctrl, ref, settings, confirm, *, u_max=None,
                           until_settled=True, cap=CAP):
    """``settings["t1"]``-second runs, each continuing from the last one's end (one
    program), until the error has stayed inside the band for ``confirm`` s (so a slow
    oscillation passing through the band does not count), the run fails or reaches
    ``cap``; just one run when not ``until_settled``."""
    traj = Trajectory()
    sol, c, r = run_chunk(label, arm, ctrl, ref, settings, u_max=u_max)
    traj.add(sol, c, r)
    while until_settled and traj.status == 0 and float(traj.ts[-1]) < cap:
        t = _settled_at(traj, ref)
        if t is not None and float(traj.ts[-1]) - t >= confirm:
            break
        sol, c, r = run_chunk(label, arm, ctrl, ref, settings, q0=sol.q[-1], qd0=sol.qd[-1],
                              held0=sol.held, u_max=u_max)
        traj.add(sol, c, r)
    return traj


def record(traj, ref):
    """The numbers of a joined run under the experiments' settling rule (measured)."""
    import numpy as np

    m = records.metrics(traj.view(), ref)
    num = lambda x: float(x) if np.isfinite(float(x)) else None  # noqa: E731
    st = num(m["settling_time"])
    return dict(status=traj.status, settling_time=st, final_error=num(m["final_error"]),
                peak_torque=num(m["peak_torque"]), horizon=float(traj.ts[-1]),
                runs=len(traj.parts), integrator_steps=int(traj.num_steps.sum()),
                steps_to_settle=traj.steps_to(st), compile_time=traj.compile_time,
                run_time=traj.run_time, wall_time=traj.wall_to(st),
                wall_time_kind="measured" if st is not None else None,
                settling_time_estimate=st, extrapolated=False)


# ---------------------------------------------------------------- PD linearised

_LINEARISED = {}


def linearisation(arm, pd, ref):
    """Eigen-decomposition of the PD loop linearised at the target (central
    differences, one vmapped program): ``(lam, V, y_d)``, kept per arm size."""
    key = arm.num_pieces
    if key not in _LINEARISED:
        _LINEARISED[key] = _linearisation(arm, pd, ref)
    return _LINEARISED[key]


def _linearisation(arm, pd, ref):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import soro_spt

    n = arm.dof

    def field(y):
        q, qd = y[:n], y[n:]
        u = pd.control(arm, q, qd, ref(0.0))
        return jnp.concatenate([qd, soro_spt.forward_dynamics(arm, q, qd, u)])

    y_d = np.concatenate([np.asarray(ref(0.0)[0]), np.zeros(n)])
    step = 1e-6
    E = np.eye(2 * n) * step
    points = jnp.asarray(np.concatenate([y_d + E, y_d - E]))
    with cli.compiling(f"PD loop linearised at the target ({arm.num_pieces} pieces)"):
        f = jax.jit(jax.vmap(field)).lower(points).compile()
    F = np.asarray(f(points))
    jac = ((F[:2 * n] - F[2 * n:]) / (2 * step)).T
    lam, V = np.linalg.eig(jac)
    return lam, V, y_d


def linear_settling(lin, y_T, t_T, threshold):
    """Settling time of the linearised loop continued from ``y_T`` at ``t_T``: the last
    time ``max_i |q_i - q^d_i|`` exceeds ``threshold`` (``t_T`` if it never does), and
    the slowest mode (decay rate, frequency)."""
    import numpy as np

    lam, V, y_d = lin
    n = y_d.size // 2
    c = np.linalg.solve(V, np.asarray(y_T) - y_d)
    W = V[:n] * c  # e(tau) = Re(W @ exp(lam tau))
    rate = -lam.real
    slow = int(np.argmin(rate))
    mode = dict(decay_rate=float(rate[slow]), frequency=float(abs(lam[slow].imag)))
    if rate.min() <= 0:
        return None, mode
    amp = np.abs(W)
    hi = 1.0
    while float(np.max(amp @ np.exp(-rate * hi))) > threshold and hi < 1e7:
        hi *= 2
    taus = np.linspace(0.0, hi, 20001)
    err = np.zeros_like(taus)
    for i in range(0, taus.size, 2000):
        block = taus[i:i + 2000]
        err[i:i + 2000] = np.max(np.abs((W @ np.exp(np.outer(lam, block))).real), 0)
    above = np.flatnonzero(err > threshold)
    tau = 0.0 if above.size == 0 else taus[min(above[-1] + 1, taus.size - 1)]
    return float(t_T + tau), mode


# ---------------------------------------------------------------- the paper's table

def _setup(pieces, fast):
    config = dict(paper.EXPERIMENT_1, pieces=pieces, fast=fast)
    arm, partition, ref = paper.setup(config)
    return config, arm, partition, ref


def _band(arm, ref):
    """The settling band: ``SETTLING_BAND`` of the initial error ``max |q^d - q(0)|`` (the
    runs start from the straight rod, the rest strain)."""
    import numpy as np

    import soro_spt

    q0 = np.asarray(soro_spt.rest_strain(arm))
    return records.SETTLING_BAND * float(np.abs(np.asarray(ref(0.0)[0]) - q0).max())


def _confirm(period):
    """How long a continued run must stay inside the band: a run (10 s), the settling
    rule's dwell, and one period of the slowest oscillation when it is known."""
    return max(FAIR["t1"], records.SETTLING_MIN_DWELL, period or 0.0)


def run_spt(pieces, fast, cfg=SPT, repeat=1):
    """The SPT row with the paper's gains: ``(record, Trajectory)``."""
    config, arm, partition, ref = _setup(pieces, fast)
    ctrl = controllers.make("spt", config, partition)
    settings = dict(t1=cfg["t1"], h_fast=cfg["h_fast"], slow_every=cfg["slow_every"],
                    solver=_solver("dopri5"), max_steps=4096, **TOLERANCES)
    label = f"SPT, {pieces} pieces, {cfg['t1']:g} s"
    traj = simulate_until_settled(label, arm, ctrl, ref, settings, 0.0, until_settled=False)
    for _ in range(repeat - 1):  # more runs of the same program: keep the fastest
        _, _, r = run_chunk(label, arm, ctrl, ref, settings)
        traj.walls[0] = min(traj.walls[0], r)
    rec = record(traj, ref)
    rec.update(controller="spt", gains=dict(kp=KP, kd=KD, tau=1.0), solver="dopri5",
               config=dict(settings, solver="dopri5", hold="acceleration"))
    return rec, traj


def run_pd(pieces, cfg=PD, full=False, repeat=1, solver="dopri5", fast=None):
    """The PD row with the paper's gains: ``(record, Trajectory)``; one run of
    ``cfg["t1"]`` s, extrapolated, or (``full``) continued until it settles."""
    import numpy as np

    config, arm, partition, ref = _setup(pieces, fast or pieces - 1)
    ctrl = controllers.make("pd", config, partition)
    settings = dict(t1=cfg["t1"], h_fast=cfg["dt"], slow_every=1, solver=_solver(solver),
                    max_steps=100_000, **TOLERANCES)
    lin = linearisation(arm, ctrl, ref)
    threshold = _band(arm, ref)
    _, mode = linear_settling(lin, lin[2], 0.0, threshold)
    period = 2 * np.pi / mode["frequency"] if mode["frequency"] > 0 else None
    label = f"PD ({solver}), {pieces} pieces, {cfg['t1']:g} s"
    traj = simulate_until_settled(label, arm, ctrl, ref, settings, _confirm(period),
                                  until_settled=full)
    for _ in range(repeat - 1 if not full else 0):
        _, _, r = run_chunk(label, arm, ctrl, ref, settings)
        traj.walls[0] = min(traj.walls[0], r)
    rec = record(traj, ref)
    rec.update(controller="pd", gains=dict(kp=KP, kd=KD), solver=solver, slowest_mode=mode,
               config=dict(settings, solver=solver, hold="continuous"))
    if rec["settling_time"] is None and rec["status"] == 0:
        sol = traj.parts[-1]
        T = float(traj.ts[-1])
        y_T = np.concatenate([np.asarray(sol.q[-1]), np.asarray(sol.qd[-1])])
        est, _ = linear_settling(lin, y_T, T, threshold)
        # Cost per simulated second from the second half of the last run.
        w = records.evaluation_weights(sol)
        half = w.size // 2
        per_second = traj.walls[-1] * w[half:].sum() / w.sum() / (
            float(sol.ts[-1]) - float(sol.ts[half]))
        rec["wall_per_simulated_second"] = float(per_second)
        if est is not None:
            rec.update(settling_time_estimate=est, extrapolated=True,
                       wall_time=traj.run_time + per_second * (est - T),
                       wall_time_kind="extrapolated")
    return rec, traj


def paper_table(rows_cfg, a):
    rows, trajs = [], {}
    for pieces, fast, slow in rows_cfg:
        runs = [("spt", "dopri5")] + [("pd", s) for s in a.pd_solvers]
        for name, solver in runs:
            if name == "spt":
                rec, traj = run_spt(pieces, fast, SPT, repeat=a.repeat)
            else:
                rec, traj = run_pd(pieces, a.pd_cfg, full=a.full, solver=solver, fast=fast,
                                   repeat=a.repeat)
            rec.update(pieces=pieces, fast=fast, slow=slow,
                       paper_time=PAPER[(pieces, fast, slow)][0 if name == "spt" else 1])
            rows.append(rec)
            trajs[(pieces, name if len(a.pd_solvers) == 1 or name == "spt"
                   else f"{name} ({solver})")] = traj
            print(f"  {pieces} pieces {name.upper()} ({solver}): settling {_settle_text(rec)}, "
                  f"wall to steady state {_wall_text(rec)}, {rec['integrator_steps']} steps "
                  f"over {cli.fmt(rec['horizon'])} s", flush=True)
    return rows, trajs


# ---------------------------------------------------------------- the fair table

#: Controllers that keep the plant's viscoelastic forces in the loop (stiff: the
#: --solver choice applies); the others invert the plant (Dopri5, one step a period).
KEEPS_PLANT = ("pd", "robust")


def initial_gains(name):
    """Where tuning starts: INITIAL_GAINS here, else experiments.controllers'
    INITIAL_GAINS, else the paper's kp, kd."""
    extra = getattr(controllers, "INITIAL_GAINS", {})
    return dict(INITIAL_GAINS.get(name) or extra.get(name) or {"kp": KP, "kd": KD})


def fair_table(rows_cfg, paper_rows, a):
    """Tune every controller (same cost, rates, hold and bound), then simulate it until
    it settles."""
    import jax.numpy as jnp

    import soro_spt
    from soro_spt import measures
    from soro_spt.tune import DEFAULT_COST_WEIGHTS, tune

    names = a.fair_controllers or list(FAIR_CONTROLLERS)
    rows, trajs = [], {}
    for pieces, fast, slow in rows_cfg:
        config, arm, partition, ref = _setup(pieces, fast)
        u_max = max(r["peak_torque"] for r in paper_rows if r["pieces"] == pieces
                    and r["peak_torque"] is not None)
        for name in names:
            solver = a.fair_solver if name in KEEPS_PLANT else "dopri5"
            settings = dict(FAIR, solver=_solver(solver), **TOLERANCES,
                            max_steps=FAIR_MAX_STEPS[solver if name in KEEPS_PLANT else "spt"])
            g0 = initial_gains(name)

            def cost(g, name=name, settings=settings):
                ctrl = controllers.make(name, config, partition, **g)
                sol = soro_spt.simulate(arm, ctrl, ref, throw=False,
                                        u_max=jnp.asarray(u_max, float),
                                        differentiation=a.fair_mode, **settings)
                return measures.cost(sol, ref, **DEFAULT_COST_WEIGHTS)

            t0 = time.perf_counter()
            print(f"tuning {name.upper()} ({pieces} pieces, {solver}): {a.fair_steps} Adam "
                  f"steps from " + ", ".join(f"{k} = {cli.fmt(v)}" for k, v in g0.items()),
                  flush=True)

            def log(i, J, g, t0=t0):
                first = (f" (compiling the gradient and the first step: "
                         f"{cli.fmt(time.perf_counter() - t0)} s)" if i == 0 else "")
                print(f"    iterate {i}: J = {cli.fmt(J)}, " + ", ".join(
                    f"{k} = {cli.fmt(float(v))}" for k, v in g.items()) + first, flush=True)

            try:
                res = tune(cost, g0, steps=a.fair_steps, learning_rate=FAIR_LEARNING_RATE,
                           callback=log, mode=a.fair_mode)
            except (TypeError, ValueError, NotImplementedError) as err:
                print(f"    skipped {name}: {str(err).splitlines()[0]}", flush=True)
                continue
            tune_time = time.perf_counter() - t0
            gains = {k: float(v) for k, v in res.final_gains.items()}
            ctrl = controllers.make(name, config, partition, **gains)
            label = f"{name.upper()} (tuned, {solver}), {pieces} pieces, {FAIR['t1']:g} s"
            traj = simulate_until_settled(label, arm, ctrl, ref, settings, _confirm(None),
                                          u_max=u_max)
            rec = record(traj, ref)
            rec.update(controller=name, pieces=pieces, fast=fast, slow=slow, tuned_gains=gains,
                       initial_gains=g0, costs=[float(c) for c in res.costs],
                       cost=float(min(res.costs)),
                       tuning_time=tune_time, tuning_compile_time=res.compile_time,
                       u_max=u_max, solver=solver,
                       config=dict(settings, solver=solver, hold="acceleration"))
            rows.append(rec)
            trajs[(pieces, name)] = traj
            print(f"  {pieces} pieces {name.upper()} tuned: settling {_settle_text(rec)}, peak "
                  f"|u| {cli.fmt(rec['peak_torque'])} (bound {cli.fmt(u_max)}), tuning "
                  f"{cli.fmt(tune_time)} s", flush=True)
    return rows, trajs


# ---------------------------------------------------------------- output

def _settle_text(r):
    if r["settling_time"] is not None:
        return f"{cli.fmt(r['settling_time'])} s"
    if r.get("settling_time_estimate") is not None:
        return f"~{cli.fmt(r['settling_time_estimate'])} s (extrapolated)"
    return "never"


def _wall_text(r):
    if r["wall_time"] is None:
        return "-"
    return f"{cli.fmt(r['wall_time'])} s" + (" (extrapolated)" if r["extrapolated"] else "")


def paper_caption(a):
    how = ("simulated until it settles" if a.full else
           f"simulated for {a.pd_cfg['t1']:g} s, its settling time extrapolated from the loop "
           "linearised at the target")
    return (f"Table 1 with the paper's settings: SPT and PD both with Kp = {KP:g}, Kd = {KD:g} "
            f"(experiment 1's gains; the paper does not give its PD gains). SPT: h_f = "
            f"{SPT['h_fast']:g} s, h_s = {SPT['h_fast'] * SPT['slow_every']:g} s, targets held, "
            f"Dopri5, {SPT['t1']:g} s. PD: the continuous law, {' and '.join(a.pd_solvers)} "
            f"solver, {how}. rtol 1e-6, atol 1e-8; wall time without compilation.")


def fair_caption(rows, steps):
    bounds = {r["pieces"]: r["u_max"] for r in rows}
    return (f"Fair Table 1: every controller's gains tuned by Adam on log gains ({steps} steps, "
            f"learning rate {FAIR_LEARNING_RATE:g}, the cost soro_spt.tune.DEFAULT_COST_WEIGHTS "
            f"over {FAIR['t1']:g} s), the same rates (h_f = {FAIR['h_fast']:g} s, h_s = "
            f"{FAIR['h_fast'] * FAIR['slow_every']:g} s), the same hold (each law re-formed at "
            "the current state between its samples) and the same force bound (saturation "
            "|u_i| <= u_max in the simulation, u_max = the larger peak |u| of the paper-gain "
            "SPT and PD runs: " + ", ".join(f"{cli.fmt(v)} at {p} pieces"
                                            for p, v in bounds.items()) +
            "); every row simulated until it settles (none extrapolated).")


PAPER_COLUMNS = [("pieces", "pieces"), ("split", "fast/slow"), ("name", "controller"),
                 ("solver", "solver"), ("settle", "settling (simulated)"), ("final_error", "final error"),
                 ("wall", "wall to steady state"), ("compile_time", "compile (s)"),
                 ("integrator_steps", "steps"), ("paper", "paper (A100)"),
                 ("ratio", "paper / this")]
FAIR_COLUMNS = [("pieces", "pieces"), ("split", "fast/slow"), ("name", "controller"),
                ("gains", "tuned gains"), ("cost", "J"), ("settle", "settling (s)"),
                ("final_error", "final error"), ("peak_torque", "peak |u|"),
                ("wall", "wall to steady state"), ("integrator_steps", "steps"),
                ("solver", "solver"), ("extrapolated", "extrapolated")]


def _display(r, fair=False):
    d = dict(r, split=f"{r['fast']} / {r['slow']}", name=r["controller"].upper(),
             settle=_settle_text(r), wall=_wall_text(r))
    if fair:
        d["gains"] = ", ".join(f"{k} {cli.fmt(v)}" for k, v in r["tuned_gains"].items())
        d["settle"] = cli.fmt(r["settling_time"]) if r["settling_time"] is not None else "never"
        d["extrapolated"] = "no" if not r["extrapolated"] else "yes"
    else:
        cfg = (r["pieces"], r["fast"], r["slow"])
        d["paper"] = PAPER_PRINTED[cfg][0 if r["controller"] == "spt" else 1]
        d["ratio"] = (f"{cli.fmt(r['paper_time'] / r['wall_time'])}x" if r["wall_time"]
                      else "-")
    return d


def markdown(rows, columns, caption, command, fair=False):
    disp = [_display(r, fair) for r in rows]
    lines = [f"{caption}", "", f"Produced by `{command}`.", "",
             "| " + " | ".join(h for _, h in columns) + " |",
             "|" + "---|" * len(columns)]
    for d in disp:
        lines.append("| " + " | ".join(d[k] if isinstance(d.get(k), str) else cli.fmt(d.get(k))
                                       for k, _ in columns) + " |")
    return "\n".join(lines) + "\n"


def text_table(rows, columns, fair=False):
    return cli.table([_display(r, fair) for r in rows], columns)


def wall_time_figure(rows, path):
    """Wall time to steady state beside the paper's, log scale, as points (a log axis
    has no zero for bars to start from); extrapolated values are open markers,
    labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    configs = sorted({(r["pieces"], r["fast"], r["slow"]) for r in rows})
    fig, ax = plt.subplots(figsize=(7.8, 4.2))
    x = np.arange(len(configs))
    series = [("spt", "wall_time", "SPT (this code)", "C0", "o"),
              ("pd", "wall_time", "PD (this code)", "C1", "o"),
              ("spt", "paper_time", "SPT (paper, A100)", "C0", "s"),
              ("pd", "paper_time", "PD (paper, A100)", "C1", "s")]
    for i, (ctrl, key, label, color, marker) in enumerate(series):
        xs, ys, hollow = [], [], []
        for j, cfg in enumerate(configs):
            match = [r for r in rows if (r["pieces"], r["fast"], r["slow"]) == cfg
                     and r["controller"] == ctrl]
            v = match[0].get(key) if match else None
            if v is None:
                continue
            xi = x[j] + (i - 1.5) * 0.12
            extrapolated = key == "wall_time" and match[0]["extrapolated"]
            xs.append(xi)
            ys.append(v)
            hollow.append(extrapolated)
            if extrapolated:
                ax.annotate("extrapolated", (xi, v), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=color)
        xs, ys, hollow = np.array(xs), np.array(ys), np.array(hollow, bool)
        if xs.size:
            ax.plot(xs[~hollow], ys[~hollow], marker, color=color, label=label, ms=7)
            if hollow.any():
                ax.plot(xs[hollow], ys[hollow], marker, mfc="none", color=color, ms=7,
                        label=f"{label}, extrapolated")
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{p} pieces ({f} fast / {s} slow)" for p, f, s in configs])
    ax.set_ylabel("wall time to steady state (s)")
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=7, loc="center right")
    ax.set_title("time to steady state (filled: measured; open: extrapolated)", fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def error_figures(rows_cfg, trajs, out, suffix=""):
    import numpy as np

    from soro_spt import measures, plotting

    paths = []
    for pieces, fast, slow in rows_cfg:
        _, arm, _, ref = _setup(pieces, fast)
        curves = {}
        for (p, name), traj in trajs.items():
            if p != pieces:
                continue
            v = traj.view()
            curves[name.upper()] = (np.asarray(v.ts), np.asarray(measures.strain_error(v, ref)))
        band = _band(arm, ref)
        paths.append(plotting.error_histories(
            curves, os.path.join(out, f"error_{pieces}{suffix}.png"), band=band,
            title=f"{pieces} pieces ({fast} fast / {slow} slow)" + (", tuned" if suffix else "")))
    return paths


# ---------------------------------------------------------------- command line

def _parse(argv):
    ap = cli.parser("experiments.compare_pd", __doc__,
                    quick="only the 6-piece row, PD over 2 s (CI; 36 s on a quiet 2-core "
                          "CPU from an empty compilation cache, 14 s from a warm one)")
    ap.add_argument("--full", action="store_true",
                    help="simulate PD until it settles (minutes of simulated time)")
    ap.add_argument("--fair", action="store_true",
                    help="also the fair table: every controller tuned (cost: see above)")
    ap.add_argument("--fair-controllers", nargs="+", choices=FAIR_CONTROLLERS, default=None,
                    metavar="NAME", help="the controllers of the fair table (default: all, "
                                         f"{' '.join(FAIR_CONTROLLERS)})")
    ap.add_argument("--pieces", type=int, nargs="+", choices=[c[0] for c in CONFIGS],
                    default=None, help="the rows, by number of pieces (default: 6, the first "
                                       "row; 6 8 10 for the whole table)")
    ap.add_argument("--pd-horizon", type=cli.positive, default=None, metavar="S",
                    help="PD run length, s: the horizon before extrapolating, or each run "
                         "of --full (default 10; --quick 2)")
    ap.add_argument("--solver", choices=SOLVERS, nargs="+", default=None,
                    help="integrator of the loops that keep the plant's viscoelastic forces "
                         "(PD; in --fair also the robust regulator): dopri5 (explicit, "
                         "stability-limited steps) or stiff (soro_spt.stiff_solver()); both: "
                         "one PD row each, side by side. Default: stiff with --full and "
                         "--fair, dopri5 for the default short horizon (docs/performance.md, "
                         "'Stiff solver')")
    ap.add_argument("--fair-steps", type=cli.positive_int, default=FAIR_STEPS, metavar="N",
                    help="Adam steps per controller and arm size (default %(default)s)")
    ap.add_argument("--fair-mode", choices=["forward", "reverse"], default="forward",
                    help="how the tuning gradients are computed: forward mode, one tangent "
                         "per gain (default), or reverse mode (soro_spt.tune's mode)")
    ap.add_argument("--repeat", type=cli.positive_int, default=1, metavar="N",
                    help="runs of each short program, fastest kept (default 1)")
    ap.add_argument("--markdown", default=None, metavar="PATH",
                    help="Markdown table (default: next to --json, else DIR/table.md)")
    a = ap.parse_args(argv)
    a.pd_cfg = dict(QUICK_PD if a.quick else PD)
    if a.pd_horizon is not None:
        a.pd_cfg["t1"] = a.pd_horizon
    r = a.pd_cfg["t1"] / a.pd_cfg["dt"]
    if abs(r - round(r)) > 1e-9 * r:
        raise cli.CliError(f"--pd-horizon must be a whole number of PD periods "
                           f"({a.pd_cfg['dt']:g} s), got {a.pd_cfg['t1']:g}")
    default = "stiff" if a.full or a.fair else "dopri5"
    a.pd_solvers = list(dict.fromkeys(a.solver or [default]))
    a.fair_solver = a.pd_solvers[-1] if a.solver else "stiff"
    a.markdown = a.markdown or (os.path.splitext(a.json)[0] + ".md" if a.json else
                                os.path.join(a.out, "table.md"))
    return a


def _main(argv=None):
    a = _parse(argv)
    folders = [os.path.dirname(os.path.abspath(a.markdown))]
    if not a.no_figures:
        folders.append(a.out)
    cli.check_writable(json_path=a.json, folders=folders)
    jax = cli.start_jax(a)

    rows_cfg = [c for c in CONFIGS if c[0] in (a.pieces or DEFAULT_PIECES)]
    command = records.command_line("experiments.compare_pd", argv)
    t_all = time.perf_counter()
    caption = paper_caption(a)
    print(caption, flush=True)
    rows, trajs = paper_table(rows_cfg, a)
    md = markdown(rows, PAPER_COLUMNS, caption, command)
    print()
    print(text_table(rows, PAPER_COLUMNS))
    fair_rows, fair_trajs = [], {}
    if a.fair:
        print()
        fair_rows, fair_trajs = fair_table(rows_cfg, rows, a)
        fcap = fair_caption(fair_rows, a.fair_steps)
        print()
        print(fcap)
        print(text_table(fair_rows, FAIR_COLUMNS, fair=True))
        md += "\n" + markdown(fair_rows, FAIR_COLUMNS, fcap, command, fair=True)
    total = time.perf_counter() - t_all
    print(f"\ntotal wall time (compilation included): {cli.fmt(total)} s on "
          f"{jax.devices()[0].platform} ({os.cpu_count()} CPUs)")
    figures = []
    if not a.no_figures:
        figures.append(wall_time_figure(rows, os.path.join(a.out, "wall_times.png")))
        figures += error_figures(rows_cfg, trajs, a.out)
        if a.fair:
            figures += error_figures(rows_cfg, fair_trajs, a.out, suffix="_fair")
        print("figures:", ", ".join(figures))
    with open(a.markdown, "w") as f:
        f.write(md)
    config = dict(arm="paper", gains=dict(kp=KP, kd=KD), strain=STRAIN,
                  pieces=[c[0] for c in rows_cfg], spt=dict(SPT, solver="dopri5"),
                  pd=dict(a.pd_cfg, solvers=a.pd_solvers), full=a.full, cap=CAP,
                  settling=dict(band=records.SETTLING_BAND,
                                min_dwell=records.SETTLING_MIN_DWELL),
                  tolerances=TOLERANCES, fair=a.fair,
                  fair_settings=dict(FAIR, adam_steps=a.fair_steps, solver=a.fair_solver,
                                     gradient_mode=a.fair_mode,
                                     learning_rate=FAIR_LEARNING_RATE,
                                     initial_gains={n: initial_gains(n) for n in
                                                    (r["controller"] for r in fair_rows)})
                  if a.fair else None)
    payload = records.write_json(
        a.json, experiment="compare_pd", command=command, config=config,
        rows=[dict(r, table="paper") for r in rows] + [dict(r, table="fair") for r in fair_rows],
        captions=dict(paper=caption, fair=fair_caption(fair_rows, a.fair_steps) if a.fair else None),
        total_wall_time=total, figures=figures, markdown=a.markdown,
        devices=[str(d) for d in jax.devices()], cpus=os.cpu_count())
    print(f"markdown: {a.markdown}" + (f" | json: {a.json}" if a.json else ""))
    return payload


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
