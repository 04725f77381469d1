"""Helpers still used by ``experiments.compare_pd`` and ``benchmarks.bench_sweep``.

New code uses :mod:`experiments.cli` (command line, JAX start-up, compile-and-time)
and :mod:`experiments.records` (JSON schema, measures of a run); the functions here
delegate to them, so both follow one settling rule and one JSON encoding.
"""

from __future__ import annotations

import argparse
import json
import os

from experiments import cli, records

clean = records.clean
compiled_run = cli.compiled_run
evaluation_weights = records.evaluation_weights
time_to = records.time_to


def enable_x64():
    import jax

    jax.config.update("jax_enable_x64", True)


def parser(prog: str, doc: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=f"python -m experiments.{prog}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small configuration for CI (< 1 min)")
    ap.add_argument("--json", default=None, metavar="PATH", help="write all numbers here")
    ap.add_argument("--out", default=f"out/{prog}", metavar="DIR",
                    help="folder for the PNG figures (default %(default)s)")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    return ap


def write_json(path, payload):
    if not path:
        return
    d = os.path.dirname(path)
    if d:
        os.makedirs(d, exist_ok=True)
    with open(path, "w") as f:
        json.dump(clean(payload), f, indent=1)


def spt_setup(pieces, fast, kp, kd, strain, **arm_overrides):
    """The paper arm, the proximal partition, the SPT controller and the set point."""
    import jax.numpy as jnp

    import soro_spt
    from soro_spt.control import FastBackstepping, SetPoint, SPTController
    from soro_spt.partition import Partition

    arm = soro_spt.paper_arm(pieces, **arm_overrides)
    ctrl = SPTController(Partition.proximal(pieces, fast),
                         FastBackstepping(jnp.asarray(kp, float), jnp.asarray(kd, float)))
    return arm, ctrl, SetPoint.uniform(pieces, strain)


def run_record(sol, reference, compile_time, run_time, band=records.SETTLING_BAND,
               min_dwell=records.SETTLING_MIN_DWELL):
    """:func:`experiments.records.run_row` (the settling rule of every experiment)."""
    return records.run_row(sol, reference, compile_time, run_time, band=band,
                           min_dwell=min_dwell)


def simulate_spt_timed(arm, ctrl, reference, repeat=1, model=None, **kw):
    """``simulate_spt`` (``throw=False``) AOT-compiled and timed: ``(sol, compile_s, run_s)``.

    ``model``: the controller's arm (traced, like ``arm``); ``kw``: the static settings.
    """
    from soro_spt.simulate import simulate_spt

    kw = dict(dict(plant="full", hold="acceleration", rtol=1e-6, atol=1e-8, max_steps=4096), **kw)
    return compiled_run(
        lambda arm, ctrl, ref, model: simulate_spt(arm, ctrl, ref, throw=False, model=model, **kw),
        arm, ctrl, reference, model, repeat=repeat, key=("simulate_spt", tuple(sorted(kw.items()))),
        what="SPT")


def simulate_pd_timed(arm, ctrl, reference, repeat=1, **kw):
    """``simulate_pd`` (``throw=False``) AOT-compiled and timed: ``(sol, compile_s, run_s)``."""
    from soro_spt.simulate import simulate_pd

    kw = dict(dict(hold="acceleration", rtol=1e-6, atol=1e-8, max_steps=4096), **kw)
    return compiled_run(lambda arm, ctrl, ref: simulate_pd(arm, ctrl, ref, throw=False, **kw),
                        arm, ctrl, reference, repeat=repeat,
                        key=("simulate_pd", tuple(sorted(kw.items()))), what="PD")
