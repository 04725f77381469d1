"""What the two Table 1 programs share: the paper's rows and settings, the timed runs
continued until they settle (soro_spt.analysis.simulate_until), their rows, and the
table's text and Markdown (experiments.compare_pd: the paper's table;
experiments.fair_table: the fair one; docs/table1.md)."""

from __future__ import annotations

from experiments import cli, paper, records, runtime

CONFIGS = paper.TABLE_1
PAPER = paper.PAPER_TABLE_1_TIMES
#: The paper's times as printed (its Table 1: minutes for SPT, hours for PD).
PAPER_PRINTED = {(6, 4, 2): ("18.01 min", "51.46 h"), (8, 5, 3): ("30.87 min", "68.29 h"),
                 (10, 7, 3): ("32.39 min", "107.43 h")}
KP, KD = paper.EXPERIMENT_1["kp"], paper.EXPERIMENT_1["kd"]
STRAIN = paper.EXPERIMENT_1["strain"]
TOLERANCES = dict(rtol=1e-6, atol=1e-8)
#: Simulated-time cap of a run continued until it settles (s).
CAP = 2000.0
#: The continued runs' length (s): also the least time inside the band that confirms.
RUN_LENGTH = 10.0
SOLVERS = ("dopri5", "stiff")


def solver(name):
    import diffrax

    import soro_spt

    return soro_spt.stiff_solver() if name == "stiff" else diffrax.Dopri5()


def setup(pieces, fast):
    """``(config, arm, partition, reference)`` of a row."""
    config = dict(paper.EXPERIMENT_1, pieces=pieces, fast=fast)
    arm, partition, ref = paper.setup(config)
    return config, arm, partition, ref


def band(arm, ref):
    """The settling band: ``SETTLING_BAND`` of the initial error ``max |q^d - q(0)|`` (the
    runs start from the straight rod, the rest strain)."""
    import numpy as np

    import soro_spt

    q0 = np.asarray(soro_spt.rest_strain(arm))
    return records.SETTLING_BAND * float(np.abs(np.asarray(ref(0.0)[0]) - q0).max())


def confirm(period):
    """How long a continued run must stay inside the band: a run, the settling rule's
    dwell, and one period of the slowest oscillation when it is known."""
    return max(RUN_LENGTH, records.SETTLING_MIN_DWELL, period or 0.0)


class TimedRuns:
    """``run(q0, qd0, held0) -> Solution`` for ``soro_spt.analysis.simulate_until``: one
    program (``runtime.compiled_run``, kept per settings, controller structure and arm
    shape), its compilation and each run's wall time recorded. ``None`` initial values:
    the rest strain, at rest, held zeros in the structure of ``ctrl.init`` (the first
    sample replaces them); ``u_max`` ``None``: no bound (the same program)."""

    def __init__(self, label, arm, ctrl, ref, settings, u_max=None):
        self.label, self.arm, self.ctrl, self.ref = label, arm, ctrl, ref
        self.settings, self.u_max = settings, u_max
        self.walls, self.compile_time = [], 0.0

    def __call__(self, q0, qd0, held0):
        import jax
        import jax.numpy as jnp

        import soro_spt
        from soro_spt.terms import ModelTerms

        arm, ctrl, ref = self.arm, self.ctrl, self.ref
        q0 = soro_spt.rest_strain(arm) if q0 is None else q0
        qd0 = jnp.zeros(arm.dof) if qd0 is None else qd0
        if held0 is None:
            shapes = jax.eval_shape(lambda c, a, q, v: c.init(ModelTerms(a, q, v), 0.0, q, v,
                                                              ref(0.0)), ctrl, arm, q0, qd0)
            held0 = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        u_max = jnp.asarray(jnp.inf if self.u_max is None else self.u_max, float)
        settings = self.settings

        def go(arm, ctrl, ref, q0, qd0, held0, u_max):
            return soro_spt.simulate(arm, ctrl, ref, throw=False, q0=q0, qd0=qd0, held0=held0,
                                     u_max=u_max, **settings)

        key = ("table1", tuple(sorted((k, repr(v)) for k, v in settings.items())))
        sol, c, r = runtime.compiled_run(go, arm, ctrl, ref, q0, qd0, held0, u_max, key=key,
                                     what=self.label)
        self.compile_time += c
        self.walls.append(r)
        return sol

    def repeat_first(self, times):
        """Run the first run ``times`` more times and keep its fastest wall time."""
        for _ in range(times):
            first = self.walls[0]
            self(None, None, None)
            self.walls[0] = min(first, self.walls.pop())


def until_settled(label, arm, ctrl, ref, settings, confirm_s, *, u_max=None, settle=True):
    """``(joined, parts, runs)``: ``settings["t1"]``-second runs, each continuing from the
    last one's end, until the error has stayed inside the band for ``confirm_s`` s, a
    run fails or ``CAP`` is reached; one run when not ``settle``."""
    from soro_spt.analysis import simulate_until

    runs = TimedRuns(label, arm, ctrl, ref, settings, u_max)
    t1 = settings["t1"]
    joined, parts = simulate_until(arm, ctrl, ref, t1=t1, confirm=confirm_s,
                                   cap=CAP if settle else t1, run=runs)
    return joined, parts, runs


def record(joined, parts, runs, ref):
    """The numbers of a joined run under the experiments' settling rule (measured)."""
    from soro_spt.analysis import run_row, steps_to, wall_to

    row = run_row(joined, ref, runs.compile_time, float(sum(runs.walls)))
    st = row["settling_time"]
    row.update(runs=len(parts), steps_to_settle=steps_to(joined, st),
               wall_time=wall_to(parts, runs.walls, st),
               wall_time_kind="measured" if st is not None else None,
               settling_time_estimate=st, extrapolated=False)
    return row


# ---------------------------------------------------------------- text and Markdown

def settle_text(r):
    if r["settling_time"] is not None:
        return f"{cli.fmt(r['settling_time'])} s"
    if r.get("settling_time_estimate") is not None:
        return f"~{cli.fmt(r['settling_time_estimate'])} s (extrapolated)"
    return "never"


def wall_text(r):
    if r["wall_time"] is None:
        return "-"
    return f"{cli.fmt(r['wall_time'])} s" + (" (extrapolated)" if r["extrapolated"] else "")


def display(r):
    """A row's cells for the tables (both tables' columns)."""
    return dict(r, split=f"{r['fast']} / {r['slow']}", name=r["controller"].upper(),
                settle=settle_text(r), wall=wall_text(r))


def markdown(rows, columns, caption, command):
    """``rows`` (:func:`display`-ed) as a Markdown table under its caption and command."""
    lines = [f"{caption}", "", f"Produced by `{command}`.", "",
             "| " + " | ".join(h for _, h in columns) + " |",
             "|" + "---|" * len(columns)]
    for d in rows:
        lines.append("| " + " | ".join(d[k] if isinstance(d.get(k), str) else cli.fmt(d.get(k))
                                       for k, _ in columns) + " |")
    return "\n".join(lines) + "\n"


def error_figures(rows_cfg, runs, out, suffix=""):
    """One strain-error history figure per arm size: ``runs[(pieces, name)]`` joined
    Solutions."""
    import os

    from soro_spt import plotting

    paths = []
    for pieces, fast, slow in rows_cfg:
        _, arm, _, ref = setup(pieces, fast)
        paths.append(plotting.run_error_histories(
            {name.upper(): sol for (p, name), sol in runs.items() if p == pieces}, ref,
            os.path.join(out, f"error_{pieces}{suffix}.png"), band=band(arm, ref),
            title=f"{pieces} pieces ({fast} fast / {slow} slow)" + (", tuned" if suffix else "")))
    return paths
