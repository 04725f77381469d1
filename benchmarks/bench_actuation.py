"""Tendon actuation: agreement with soromox, and its cost inside the forward dynamics.

    python -m benchmarks.bench_actuation [--quick] [--json PATH] [--pieces N ...]
                                         [--states S] [--seed SEED] [--repeats R]
                                         [--soromox-python PATH] [--no-soromox] [--fast-loops]

On the preset tendon arms (``soro_spt.actuation.tendon_arm(N)``: the paper's arm, two
sections of four tendons, the first section's ending half way), two measurements:

1. **Agreement with soromox** (PyPI ``soromox==0.5.0``, ``pip install -e '.[bench]'``):
   each tendon mapped to a soromox ``ThreadlikeRouting.linear`` path (intercept
   ``(0, y, z)``, slope 0, the same inclusive span of pieces), one
   ``ThreadlikeActuator.tendons`` on ``PCS.from_links`` (same piece lengths, 5 Gauss
   points, rotational strains not scaled by the length); at S seeded random strains
   (bending ~ N(0, 1) rad/m, shear and stretch ~ N(0, 0.1) about the rest strain) and
   random tensions (uniform in [0, 20] N), ``actuation.forces(arm, q, a)`` against
   soromox's ``actuation_force(q - q_rest, a)``: the largest absolute difference and
   the largest relative one (``|du|_inf / |u|_inf`` per state). Both codes are also
   checked on the straight rod against the closed form ``T L (0, -z, y, -1, 0, 0)``
   per spanned piece (a tendon at ``+y``: a positive moment about ``z``, a
   compression). soromox runs in its own interpreter (``--soromox-python``; default
   this one when it can import soromox), so its import cannot change the timings of
   part 2; without it that part is skipped with one line. soromox's Gauss-Legendre
   weights are off by about 5e-8, so ~1e-7 relative is the expected agreement.
2. **Cost of actuation in the forward dynamics**: ``forward_dynamics(arm, q, qd, u)``
   with a given ``u`` against the same with ``u = actuation.forces(arm, q, a)``
   computed inside the jitted function: (a) one jitted call from Python (median of many
   interleaved calls, dispatch included) and (b) per evaluation inside a jitted RK4
   rollout (dt = 1e-3 from the straight rod, constant ``u`` or constant tensions;
   interleaved rounds: median wall clock, min wall clock, median process CPU time,
   the steadier figure on a loaded machine): the ratio actuated / given (target
   <= 1.2); beside them the same rollout with ``qdd = 1e-6 B(q) a`` (the routing alone).
   ``--fast-loops`` (the XLA:CPU flag the README's settings use): the evaluation is
   about 3x cheaper and the routing's share larger.

Timings on a shared machine are noisy: compare numbers from one run; the ratio is
measured side by side. The CPU model is printed and written with the results.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time

from benchmarks.bench_dynamics import DT, rk4_rollout
from experiments import cli, runtime

PIECES = (6, 10)
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TENSION_MAX = 20.0
BENDING_SCALE, LINEAR_SCALE = 1.0, 0.1
SOROMOX_GAUSS_POINTS = 5


def cpu_model() -> str:
    """``lscpu``'s "Model name", else what :mod:`platform` knows."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    for line in out.splitlines():
        if line.strip().startswith("Model name"):
            return line.split(":", 1)[1].strip()
    import platform

    return platform.processor() or platform.machine()


# ---------------------------------------------------------------------------
# soromox, in its own interpreter: reads the arms on stdin, prints one JSON line
# ---------------------------------------------------------------------------


def soromox_worker(stream=sys.stdin):
    """For every arm of the request: soromox's forces at the states and ``B`` on the straight rod."""
    request = json.load(stream)
    import inspect

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import soromox
    from soromox.actuation.threadlike import ThreadlikeActuator, ThreadlikeRouting
    from soromox.systems.components.links import LinkSpec
    from soromox.systems.pcs.structures import PCSStructure

    # soromox 0.5 builds have named the straight reference strain either way.
    key = ("reference_strain" if "reference_strain" in inspect.signature(LinkSpec.circular).parameters
           else "rest_strain")
    results = []
    for spec in request["arms"]:
        links = [LinkSpec.circular(length=length, radius=spec["radius"], density=spec["density"],
                                   **{key: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]},
                                   young_modulus=spec["young"], poisson_ratio=spec["poisson"])
                 for length in spec["piece_lengths"]]
        routing = ThreadlikeRouting.linear(
            intercept=jnp.array([[0.0, y, z] for y, z in spec["offsets"]]), slope=0.0,
            start_segment_index=tuple(first for first, _ in spec["spans"]),
            end_segment_index=tuple(last for _, last in spec["spans"]))
        robot = soromox.PCS.from_links(
            links, structure=PCSStructure(num_gauss_points=request["gauss_points"],
                                          scale_rotational_basis_by_length=False),
            gravity=jnp.array(spec["gravity"]), base_pose=jnp.array(spec["base_pose"]),
            actuators=ThreadlikeActuator.tendons(routing), backend="jax")
        force = jax.jit(lambda dq, a: robot.actuation_force(dq, a))
        dqs, efforts = jnp.array(spec["strain_deviations"]), jnp.array(spec["tensions"])
        forces = np.stack([np.asarray(force(dq, a)) for dq, a in zip(dqs, efforts)])
        straight = jax.jacfwd(lambda a: force(jnp.zeros(dqs.shape[1]), a))(jnp.zeros(efforts.shape[1]))
        results.append({"forces": forces.tolist(), "straight_matrix": np.asarray(straight).tolist()})
    print(json.dumps({"version": soromox.__version__, "jax": jax.__version__, "arms": results}))


def _run_soromox(python, request):
    """soromox's answer to ``request``, or ``None`` with the reason printed on one line."""
    cmd = [python, "-m", "benchmarks.bench_actuation", "--soromox-worker"]
    try:
        out = subprocess.run(cmd, input=json.dumps(request), capture_output=True, text=True,
                             check=True, timeout=3600, cwd=ROOT)
    except subprocess.CalledProcessError as err:
        last = (err.stderr or "").strip().splitlines()[-1:] or [f"exit status {err.returncode}"]
        print(f"soromox: skipped (its run failed: {last[0]})")
        return None
    except (OSError, subprocess.TimeoutExpired) as err:
        print(f"soromox: skipped (its run failed: {err})")
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def soromox_python(a):
    """The interpreter that runs soromox, or ``None`` (the reason printed on one line)."""
    if a.no_soromox:
        print("soromox: skipped (--no-soromox)")
        return None
    if a.soromox_python is not None:
        return a.soromox_python
    if importlib.util.find_spec("soromox") is None:
        print("soromox: skipped (not installed: pip install -e '.[bench]', or pass --soromox-python)")
        return None
    return sys.executable


# ---------------------------------------------------------------------------
# 1. agreement with soromox
# ---------------------------------------------------------------------------


def _tendon_spec(actuation, num_pieces):
    """Per tendon ``(y, z)`` and ``(first, last)``; ``ValueError`` for a routing that soromox's
    linear path with slope 0 cannot express (an offset that changes along the span)."""
    import numpy as np

    offsets, spans = [], []
    for k, tendon in enumerate(actuation.actuators):
        d = np.asarray(tendon.piece_offsets(num_pieces))
        first, last = tendon.span(num_pieces)
        inside = d[first:last + 1].reshape(-1, 2)
        if not np.all(inside == inside[0]):
            raise ValueError(f"tendon {k}: only offsets constant along the span map to "
                             f"soromox's linear routing with slope 0")
        offsets.append([float(v) for v in inside[0]])
        spans.append([first, last])
    return offsets, spans


def straight_rod_matrix(arm, offsets, spans):
    """``B`` of unit tensions on the straight rod, in closed form: ``L (0, -z, y, -1, 0, 0)``
    on each spanned piece of length ``L``."""
    import numpy as np

    lengths = np.asarray(arm.lengths)
    out = np.zeros((arm.num_pieces, 6, len(offsets)))
    for k, ((y, z), (first, last)) in enumerate(zip(offsets, spans)):
        for i in range(first, last + 1):
            out[i, :, k] = lengths[i] * np.array([0.0, -z, y, -1.0, 0.0, 0.0])
    return out.reshape(6 * arm.num_pieces, len(offsets))


def agreement_cases(pieces, states, seed):
    """Per N: the arm, its tendons, the seeded states and tensions, our forces and ``B``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import soro_spt as ss
    from soro_spt.actuation import tendon_arm

    cases = []
    for n in pieces:
        arm, act = tendon_arm(n)
        rng = np.random.default_rng([seed, n])
        scale = np.tile([BENDING_SCALE] * 3 + [LINEAR_SCALE] * 3, n)
        q_rest = np.asarray(ss.rest_strain(arm))
        dq = rng.normal(size=(states, arm.dof)) * scale
        tensions = rng.uniform(0.0, TENSION_MAX, size=(states, act.size))
        forces = jax.jit(jax.vmap(lambda q, a: act.forces(arm, q, a)))
        ours = np.asarray(forces(jnp.asarray(q_rest + dq), jnp.asarray(tensions)))
        offsets, spans = _tendon_spec(act, n)
        cases.append({
            "N": n, "arm": arm, "offsets": offsets, "spans": spans, "forces": ours,
            "straight_matrix": np.asarray(jax.jit(lambda q: act.matrix(arm, q))(jnp.asarray(q_rest))),
            "request": {
                "piece_lengths": np.asarray(arm.lengths).tolist(), "radius": float(arm.radius),
                "density": float(arm.density), "young": float(arm.young),
                "poisson": float(arm.poisson), "gravity": np.asarray(arm.gravity).tolist(),
                # [qx, qy, qz, qw, x, y, z], the identity (soromox's default is upright):
                # the actuation force is a body-frame quantity, no base pose changes it
                "base_pose": [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                "offsets": offsets, "spans": spans,
                "strain_deviations": dq.tolist(), "tensions": tensions.tolist()}})
    return cases


def agreement(a, python):
    """Rows of part 1 (``[]`` when soromox is skipped), and soromox's version."""
    import numpy as np

    if python is None:
        return [], None
    cases = agreement_cases(a.pieces, a.states, a.seed)
    t0 = time.perf_counter()
    peer = _run_soromox(python, {"gauss_points": SOROMOX_GAUSS_POINTS,
                                 "arms": [c["request"] for c in cases]})
    if peer is None:
        return [], None
    rows = []
    for case, theirs in zip(cases, peer["arms"]):
        ours, sx = case["forces"], np.asarray(theirs["forces"])
        diff = np.abs(ours - sx)
        closed = straight_rod_matrix(case["arm"], case["offsets"], case["spans"])
        scale = np.max(np.abs(closed))
        rows.append({
            "N": case["N"], "tendons": len(case["offsets"]), "states": len(ours),
            "max_force": float(np.max(np.abs(sx))),
            "max_abs_diff": float(np.max(diff)),
            "max_rel_diff": float(np.max(np.max(diff, 1) / np.max(np.abs(sx), 1))),
            "straight_ours_rel": float(np.max(np.abs(case["straight_matrix"] - closed)) / scale),
            "straight_soromox_rel": float(np.max(np.abs(np.asarray(theirs["straight_matrix"]) - closed)) / scale),
            "offsets": case["offsets"], "spans": case["spans"]})
    print(f"soromox {peer['version']} (jax {peer['jax']}): {time.perf_counter() - t0:.0f} s in its "
          f"own interpreter", flush=True)
    return rows, peer["version"]


AGREEMENT_COLUMNS = [("N", "N"), ("tendons", "tendons"), ("states", "states"),
                     ("max_force", "max |u| (N or N m)"), ("max_abs_diff", "max abs diff"),
                     ("max_rel_diff", "max rel diff"),
                     ("straight_ours_rel", "straight rod: ours"),
                     ("straight_soromox_rel", "soromox")]


# ---------------------------------------------------------------------------
# 2. cost of the actuation inside the forward dynamics
# ---------------------------------------------------------------------------


def _timed(fn, cpu=False):
    """Wall seconds of ``fn()`` (and the process CPU seconds, all threads, if ``cpu``)."""
    import jax

    t0, c0 = time.perf_counter(), time.process_time()
    jax.block_until_ready(fn())
    wall = time.perf_counter() - t0
    return (wall, time.process_time() - c0) if cpu else wall


def cost(n, a):
    """One arm: the call and in-loop cost, given ``u`` against ``u = B(q) a`` inside."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import soro_spt as ss
    from soro_spt.actuation import tendon_arm

    arm, act = tendon_arm(n)
    q0 = ss.rest_strain(arm)
    qd0 = jnp.zeros_like(q0)
    tensions = jnp.asarray(np.random.default_rng([a.seed, n, 1]).uniform(0.0, 5.0, act.size))
    u0 = act.forces(arm, q0, tensions)

    def given(q, qd, u):
        return ss.forward_dynamics(arm, q, qd, u)

    def actuated(q, qd, t):
        return ss.forward_dynamics(arm, q, qd, act.forces(arm, q, t))

    forms = {"given": (given, u0), "actuated": (actuated, tensions)}
    out = {"N": n, "tendons": act.size}
    calls = {k: jax.jit(f) for k, (f, _) in forms.items()}
    for k, (_, p) in forms.items():
        out[f"call_{k}_compile_s"] = _timed(lambda: calls[k](q0, qd0, p))
    times = {k: [] for k in forms}
    for _ in range(a.calls):
        for k, (_, p) in forms.items():
            times[k].append(_timed(lambda: calls[k](q0, qd0, p)))
    for k in forms:
        out[f"call_{k}_us"] = 1e6 * statistics.median(times[k])
    out["call_ratio"] = out["call_actuated_us"] / out["call_given_us"]

    def forces_alone(q, qd, t):  # B(q) a alone, scaled to keep the rollout near the rest
        return 1e-6 * act.forces(arm, q, t)

    steps = 200 if a.quick else 1000
    forms["forces"] = (forces_alone, tensions)
    rolls, finals = {}, {}
    for k, (f, p) in forms.items():
        # u or the tensions enter the rollout as constants (bench_dynamics' RK4 loop)
        rolls[k] = rk4_rollout(arm, steps, lambda arm_, q, qd, f=f, p=p: f(q, qd, p))
        t0 = time.perf_counter()
        finals[k] = jax.block_until_ready(rolls[k]((q0, qd0)))
        out[f"loop_{k}_compile_s"] = time.perf_counter() - t0
    times = {k: [] for k in forms}
    for _ in range(a.repeats):
        for k in forms:
            times[k].append(_timed(lambda: rolls[k]((q0, qd0)), cpu=True))
    per = 1e6 / (4 * steps)
    for k in forms:
        wall, cpu = np.array(times[k]).T * per
        out[f"loop_{k}_us"], out[f"loop_{k}_min_us"] = float(np.median(wall)), float(np.min(wall))
        out[f"loop_{k}_cpu_us"] = float(np.median(cpu))
    for suffix in ("", "_min", "_cpu"):
        out[f"loop_ratio{suffix}"] = out[f"loop_actuated{suffix}_us"] / out[f"loop_given{suffix}_us"]
    out["loop_steps"], out["loop_rounds"], out["calls"] = steps, a.repeats, a.calls
    out["rollout_finite"] = bool(all(jnp.all(jnp.isfinite(finals[k][0])) for k in forms))
    return out


COST_COLUMNS = [("N", "N"), ("tendons", "tendons"), ("call_given_us", "call: given u (us)"),
                ("call_actuated_us", "u = B(q) a (us)"), ("call_ratio", "ratio"),
                ("loop_given_us", "in-loop: given u (us)"), ("loop_actuated_us", "u = B(q) a (us)"),
                ("loop_ratio", "ratio"), ("loop_ratio_min", "of mins"), ("loop_ratio_cpu", "of cpu"),
                ("loop_forces_us", "B(q) a alone (us)")]


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------


def _parse(argv):
    ap = cli.parser("benchmarks.bench_actuation", __doc__,
                    quick="3 states per arm, 5 rounds of 200-step rollouts, 100 calls "
                          "(about 5 minutes on a busy 2-core CPU, most of it compilation)")
    ap.add_argument("--pieces", type=cli.positive_int, nargs="+", default=None,
                    help=f"pieces of the tendon arms (default {' '.join(map(str, PIECES))})")
    ap.add_argument("--states", type=cli.positive_int, default=None,
                    help="random strain states per arm against soromox (default 8, --quick 3)")
    ap.add_argument("--seed", type=cli.nonnegative_int, default=0, help="default %(default)s")
    ap.add_argument("--repeats", type=cli.positive_int, default=None,
                    help="interleaved rounds of the rollouts (default 15, --quick 5)")
    ap.add_argument("--calls", type=cli.positive_int, default=None,
                    help="interleaved jitted calls of each form (default 500, --quick 100)")
    ap.add_argument("--soromox-python", default=None, metavar="PATH",
                    help="interpreter that can import soromox (default: this one, if it can)")
    ap.add_argument("--no-soromox", action="store_true", help="skip the comparison with soromox")
    ap.add_argument("--soromox-worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.soromox_worker:
        return a
    a.pieces = a.pieces or list(PIECES)
    for n in a.pieces:
        if n < 2:
            raise cli.CliError(f"--pieces must be >= 2 (the tendon arm has two sections), got {n}")
    a.states = a.states or (3 if a.quick else 8)
    a.repeats = a.repeats or (5 if a.quick else 15)
    a.calls = a.calls or (100 if a.quick else 500)
    if a.soromox_python is not None and not os.path.isfile(a.soromox_python):
        raise cli.CliError(f"--soromox-python: no such file {a.soromox_python!r}")
    return a


def _main(argv=None):
    a = _parse(argv)
    if a.soromox_worker:
        return soromox_worker()
    cli.check_writable(json_path=a.json)
    python = soromox_python(a)
    jax = runtime.start_jax(a)
    import jaxlib

    from experiments import records

    model = cpu_model()
    note = (f"{datetime.date.today()} | {model}, {os.cpu_count()} cores | jax {jax.__version__} | "
            f"x64{' | fast loops' if a.fast_loops else ''} | tendon_arm(N) | timings preliminary on a shared machine: the ratios matter")
    print(note, flush=True)

    rows_agree, sx_version = agreement(a, python)
    if rows_agree:
        print(f"\n1. actuation.forces against soromox {sx_version} actuation_force "
              f"({a.states} seeded states per arm, tensions in [0, {TENSION_MAX:g}] N; "
              f"rel: |du|_inf / |u|_inf per state; straight rod: both codes against "
              f"T L (0, -z, y, -1, 0, 0), relative):")
        print(cli.table(rows_agree, AGREEMENT_COLUMNS))

    print("\n2. forward_dynamics with u given against u = actuation.forces(arm, q, a) inside "
          "the jitted function (medians of interleaved repeats):", flush=True)
    rows_cost = []
    for n in a.pieces:
        t0 = time.perf_counter()
        rows_cost.append(cost(n, a))
        print(f"  N = {n}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(cli.table(rows_cost, COST_COLUMNS))
    for r in rows_cost:
        if not r["rollout_finite"]:
            print(f"warning: N = {r['N']}: a rollout is not finite")
    print(f"CPU: {model}")
    records.dump_json(a.json, {
        "note": note, "cpu_model": model, "cores": os.cpu_count(),
        "versions": {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "soromox": sx_version},
        "settings": {"pieces": a.pieces, "states": a.states, "seed": a.seed, "repeats": a.repeats,
                     "calls": a.calls, "quick": a.quick, "dt": DT,
                     "tension_max": TENSION_MAX, "bending_scale": BENDING_SCALE,
                     "linear_scale": LINEAR_SCALE, "soromox_gauss_points": SOROMOX_GAUSS_POINTS},
        "agreement": rows_agree, "cost": rows_cost})


def main(argv=None):
    return cli.main(_main, argv)


if __name__ == "__main__":
    main()
