"""Table 1 of the paper: time to steady state, hierarchical SPT vs single-layer PD.

For (6, 4, 2), (8, 5, 3) and (10, 7, 3) pieces (total, fast, slow) on the paper
arm (10 N tip load, Kp = 5, Kd = 0.5 for both controllers, xi^d = [0, 0, 0, 1, 0.5, 0]
on every piece, from the straight rod at rest):

- SPT: the multi-rate composite backstepping law (h_f = 0.01 s, h_s = 0.1 s, targets
  held) on the full PCS plant, 10 s horizon;
- PD: the compensated PD law, continuous, on the full plant (Dopri5, adaptive).

Columns: settling time (2 % band, simulated s), final error (max abs strain error at
the end), wall time to steady state (compiled run, compilation separate; the run's
wall time times the fraction of its dynamics evaluations spent before the settling
time), and the paper's A100 times. PD settles on a time scale of minutes (a lightly
damped bending mode): unless --full, it is simulated over --pd-horizon and its
settling time is extrapolated from the linearised closed loop at the target, its
wall time from the measured cost per simulated second (marked "extrapolated").
Prints the table, writes JSON (--json) and Markdown (next to it, or --markdown).
"""

from __future__ import annotations

import os
import time

from experiments import _common

CONFIGS = ((6, 4, 2), (8, 5, 3), (10, 7, 3))
#: Paper, Table 1 (A100 GPU): SPT minutes, PD hours -> seconds.
PAPER = {(6, 4, 2): (18.01 * 60, 51.46 * 3600), (8, 5, 3): (30.87 * 60, 68.29 * 3600),
         (10, 7, 3): (32.39 * 60, 107.43 * 3600)}
KP, KD = 5.0, 0.5
STRAIN = (0.0, 0.0, 0.0, 1.0, 0.5, 0.0)
SPT = dict(t1=10.0, h_fast=0.01, slow_every=10)
PD = dict(t1=10.0, dt=0.05)
QUICK_SPT = dict(t1=10.0, h_fast=0.02, slow_every=5)
QUICK_PD = dict(t1=2.0, dt=0.05)


def _pd_closed_loop(arm, pd, ref):
    import jax
    import jax.numpy as jnp

    import soro_spt

    n = arm.dof

    @jax.jit
    def f(y):
        q, qd = y[:n], y[n:]
        u = pd.control(arm, q, qd, ref(0.0))
        return jnp.concatenate([qd, soro_spt.forward_dynamics(arm, q, qd, u)])

    return f


def linear_settling(arm, pd, ref, y_T, t_T, threshold, step=1e-6):
    """Settling time of the PD loop linearised at the target, continued from ``y_T`` at
    ``t_T``: the last time ``max_i |q_i - q^d_i|`` exceeds ``threshold``, or ``t_T`` if it
    never does. Also returns the slowest closed-loop mode (decay rate, frequency)."""
    import numpy as np

    f = _pd_closed_loop(arm, pd, ref)
    n = arm.dof
    y_d = np.concatenate([np.asarray(ref.q), np.zeros(n)])
    jac = np.stack([(np.asarray(f(y_d + step * e)) - np.asarray(f(y_d - step * e))) / (2 * step)
                    for e in np.eye(2 * n)], 1)
    lam, V = np.linalg.eig(jac)
    c = np.linalg.solve(V, np.asarray(y_T) - y_d)
    W = V[:n] * c  # e(tau) = Re(W @ exp(lam tau))
    rate = -lam.real
    slow = int(np.argmin(rate))
    mode = dict(decay_rate=float(rate[slow]), frequency=float(abs(lam[slow].imag)))
    if rate.min() <= 0:
        return None, mode
    amp = np.abs(W)

    def envelope(tau):
        return float(np.max(amp @ np.exp(-rate * tau)))

    hi = 1.0
    while envelope(hi) > threshold and hi < 1e7:
        hi *= 2
    taus = np.linspace(0.0, hi, 20001)
    err = np.zeros_like(taus)
    for i in range(0, taus.size, 2000):
        block = taus[i:i + 2000]
        err[i:i + 2000] = np.max(np.abs((W @ np.exp(np.outer(lam, block))).real), 0)
    above = np.flatnonzero(err > threshold)
    tau = 0.0 if above.size == 0 else taus[min(above[-1] + 1, taus.size - 1)]
    return float(t_T + tau), mode


def run_spt(pieces, fast, cfg, repeat=1):
    arm, ctrl, ref = _common.spt_setup(pieces, fast, KP, KD, STRAIN)
    sol, c, r = _common.simulate_spt_timed(arm, ctrl, ref, repeat=repeat, **cfg)
    rec = _common.run_record(sol, ref, c, r)
    rec.update(controller="spt", wall_time_kind="measured" if rec["wall_time"] else None,
               settling_time_estimate=rec["settling_time"], config=dict(cfg, hold="acceleration"))
    return rec, sol


def run_pd(pieces, cfg, full=False, cap=2000.0, repeat=1):
    import numpy as np

    import soro_spt
    from soro_spt.control import PDController, SetPoint

    arm = soro_spt.paper_arm(pieces)
    pd = PDController(KP, KD)
    ref = SetPoint.uniform(pieces, STRAIN)
    sol, c, r = _common.simulate_pd_timed(arm, pd, ref, repeat=repeat, **cfg)
    threshold = 0.02 * float(np.abs(np.asarray(ref.q) - np.asarray(sol.q[0])).max())
    T = float(sol.ts[-1])
    y_T = np.concatenate([np.asarray(sol.q[-1]), np.asarray(sol.qd[-1])])
    est, mode = linear_settling(arm, pd, ref, y_T, T, threshold)
    # Settled only after a full period of the slowest (oscillating) mode inside the band.
    dwell = max(2.0, 2 * np.pi / mode["frequency"]) if mode["frequency"] > 0 else 2.0
    rec = _common.run_record(sol, ref, c, r, min_dwell=dwell)
    rec["min_dwell"] = dwell
    rec.update(controller="pd", slowest_mode=mode, config=dict(cfg, hold="continuous"))
    if full and rec["settling_time"] is None and est is not None:
        # Simulate to past the estimate (recompiles for the longer horizon).
        t1 = min(cap, cfg["dt"] * np.ceil(1.2 * est / cfg["dt"]))
        return run_pd(pieces, dict(cfg, t1=float(t1)), full=False, repeat=repeat)
    # Cost per simulated second from the second half (the stepping has settled down).
    w = _common.evaluation_weights(sol)
    half = w.size // 2
    per_second = r * w[half:].sum() / w.sum() / (T - float(sol.ts[half]))
    rec["wall_per_simulated_second"] = per_second
    if rec["settling_time"] is not None:
        rec.update(settling_time_estimate=rec["settling_time"], wall_time_kind="measured")
    elif est is not None:
        rec.update(settling_time_estimate=est, wall_time=r + per_second * (est - T),
                   wall_time_kind="extrapolated")
    else:
        rec.update(settling_time_estimate=None, wall_time=None, wall_time_kind=None)
    return rec, sol


def markdown(rows, command):
    def fmt_t(v):
        if v is None:
            return "-"
        if v >= 3600:
            return f"{v / 3600:.2f} h"
        if v >= 60:
            return f"{v / 60:.2f} min"
        return f"{v:.2f} s"

    lines = [f"Produced by `{command}`.", "",
             "| pieces | fast / slow | controller | settling (simulated) | final error "
             "| wall time to steady state | compile | paper (A100) | paper / this |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = r["settling_time"]
        est = r.get("settling_time_estimate")
        settle = (f"{st:.2f} s" if st is not None else
                  f"~{est:.0f} s (extrapolated)" if est is not None else "never")
        wall = fmt_t(r["wall_time"]) + (" (extrapolated)" if r.get("wall_time_kind") ==
                                        "extrapolated" else "")
        ratio = (f"{r['paper_time'] / r['wall_time']:.0f}x" if r["wall_time"] else "-")
        lines.append(f"| {r['pieces']} | {r['fast']} / {r['slow']} | {r['controller'].upper()} "
                     f"| {settle} | {r['final_error']:.1e} | {wall} | {r['compile_time']:.1f} s "
                     f"| {fmt_t(r['paper_time'])} | {ratio} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = _common.parser("compare_pd", __doc__)
    ap.add_argument("--full", action="store_true",
                    help="simulate PD until it settles (minutes of simulated time; slow)")
    ap.add_argument("--pieces", type=int, nargs="*", default=None,
                    help="only these rows (by number of pieces: 6 8 10)")
    ap.add_argument("--pd-horizon", type=float, default=None, help="PD horizon before "
                    "extrapolating, s (default 10; --quick 2)")
    ap.add_argument("--markdown", default=None, metavar="PATH", help="Markdown table path "
                    "(default: next to --json, else DIR/table.md)")
    a = ap.parse_args(argv)
    _common.enable_x64()
    import jax

    configs = [c for c in CONFIGS if a.pieces is None or c[0] in a.pieces]
    if a.quick and a.pieces is None:
        configs = configs[:1]
    spt_cfg = QUICK_SPT if a.quick else SPT
    pd_cfg = dict(QUICK_PD if a.quick else PD)
    if a.pd_horizon is not None:
        pd_cfg["t1"] = a.pd_horizon
    t_all = time.perf_counter()
    rows, sols = [], {}
    for pieces, fast, slow in configs:
        for name, runner in (("spt", lambda: run_spt(pieces, fast, spt_cfg)),
                             ("pd", lambda: run_pd(pieces, pd_cfg, full=a.full))):
            rec, sol = runner()
            paper = PAPER[(pieces, fast, slow)][0 if name == "spt" else 1]
            rec.update(pieces=pieces, fast=fast, slow=slow, paper_time=paper)
            rows.append(rec)
            sols[(pieces, name)] = sol
            st = rec["settling_time"]
            print(f"{pieces:2d} pieces ({fast}/{slow}) {name.upper():3s}: settling "
                  f"{'-' if st is None else f'{st:.2f} s'} (estimate "
                  f"{rec.get('settling_time_estimate')}), final error {rec['final_error']:.2e}, "
                  f"wall {rec['wall_time']} s ({rec.get('wall_time_kind')}), compile "
                  f"{rec['compile_time']:.1f} s, steps {rec['integrator_steps']}", flush=True)
    total = time.perf_counter() - t_all
    import sys

    args = sys.argv[1:] if argv is None else list(argv)
    command = "python -m experiments.compare_pd" + (" " + " ".join(args) if args else "")
    table = markdown(rows, command)
    print()
    print(table)
    print(f"total wall time (compilation included): {total:.1f} s on "
          f"{jax.devices()[0].platform} ({os.cpu_count()} CPUs)")
    figures = []
    if not a.no_figures:
        import numpy as np

        from soro_spt import measures, plotting
        from soro_spt.control import SetPoint

        figures.append(plotting.wall_time_bars(rows, os.path.join(a.out, "wall_times.png")))
        for pieces, fast, slow in configs:
            ref = SetPoint.uniform(pieces, STRAIN)
            curves = {name.upper(): (sols[(pieces, name)].ts,
                                     measures.strain_error(sols[(pieces, name)], ref))
                      for name in ("spt", "pd")}
            band = 0.02 * float(np.abs(np.asarray(ref.q) -
                                       np.asarray(sols[(pieces, "spt")].q[0])).max())
            figures.append(plotting.error_histories(
                curves, os.path.join(a.out, f"error_{pieces}.png"), band=band,
                title=f"{pieces} pieces ({fast} fast / {slow} slow)"))
        print("figures:", ", ".join(figures))
    payload = dict(rows=rows, total_wall_time=total, command=command, figures=figures,
                   gains=dict(kp=KP, kd=KD), rest_strain=STRAIN, arm="paper",
                   devices=[str(d) for d in jax.devices()], cpus=os.cpu_count())
    _common.write_json(a.json, payload)
    md = a.markdown or (os.path.splitext(a.json)[0] + ".md" if a.json else
                        os.path.join(a.out, "table.md"))
    d = os.path.dirname(md)
    if d:
        os.makedirs(d, exist_ok=True)
    with open(md, "w") as f:
        f.write(table)
    print("markdown:", md, "| json:", a.json)
    return payload


if __name__ == "__main__":
    main()
