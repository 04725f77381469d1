"""The shared command line: bad arguments are one line ``error: ...`` and exit 2, found
before anything compiles; --help imports no JAX; the float32 warning.

Most cases run in-process through the entry points' ``main(argv)`` (cheap: nothing
compiles); a few run as subprocesses for the real exit status and stderr.
"""

import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from benchmarks import bench_compile, bench_regulation, bench_stiff
from experiments import (cli, digital, five_axis, gradient_check, noise_delay, rates, records,
                         robust_box, robustness, runtime, sweep_gains, tendon_arm, tune_gains,
                         two_axis)
from soro_spt import precision

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NAN_STRAIN = ["--strain", "0", "0", "nan", "1", "0", "0"]

BAD = [
    (two_axis, ["--model", "young=-1"], "young"),
    (two_axis, ["--model", "foo=1"], "unknown key 'foo'"),
    (two_axis, ["--model", "young=abc"], "young"),
    (two_axis, ["--model", "young"], "KEY=VALUE"),
    (two_axis, ["--model", "young=1", "young=2"], "twice"),
    (two_axis, ["--model", "gravity=0,nan,0"], "finite"),
    (five_axis, ["--model", "tip_force=0,9"], "tip_force"),
    (two_axis, ["--t1", "-1"], "--t1"),
    (two_axis, ["--t1", "0.15", "--quick"], "whole number of slow periods"),
    (two_axis, ["--h-fast", "0"], "--h-fast"),
    (two_axis, ["--slow-every", "0"], "--slow-every"),
    (two_axis, ["--kp", "nan"], "--kp"),
    (two_axis, ["--controller", "nope"], "--controller"),
    (two_axis, NAN_STRAIN, "--strain"),
    (five_axis, ["--hold", "zero"], "--hold"),
    (sweep_gains, ["--pieces", "0"], "--pieces"),
    (sweep_gains, ["--fast", "7"], "--fast must be in 1..5"),
    (sweep_gains, ["--chunk-size", "0"], "--chunk-size"),
    (sweep_gains, ["--kp", "1", "0", "3"], "--kp"),
    (sweep_gains, ["--kd", "0.1", "1", "2.5"], "--kd"),
    (sweep_gains, ["--band", "1.5"], "--band"),
    (sweep_gains, NAN_STRAIN, "--strain"),
    (sweep_gains, ["--coordinator", "127.0.0.1:1"], "--num-processes"),
    (tune_gains, ["--pieces", "3", "--fast", "3"], "--fast must be in 1..2"),
    (tune_gains, ["--lr", "-1"], "--lr"),
    (gradient_check, ["--kp", "-1"], "--kp"),
    (tendon_arm, ["--noise", "1,2,3"], "--noise must be two"),
    (tendon_arm, ["--noise=-1,0"], "--noise must be two"),
    (tendon_arm, ["--delay", "0.015"], "--delay must be a whole number"),
    (tendon_arm, ["--model", "foo=1"], "unknown key 'foo'"),
    (tendon_arm, ["--target-tip", "1,2"], "--target-tip must be three"),
    (tendon_arm, ["--target-efforts", "1,-2"], "--target-efforts must be >= 0"),
    (tendon_arm, ["--pieces", "1"], "--pieces must be >= 2"),
    (tendon_arm, ["--box", "--model", "young=0.1"], "exclude each other"),
    (tendon_arm, ["--estimate"], "--estimate designs the filter for the sensor's noise"),
    (tendon_arm, ["--estimate", "--noise", "0,1e-3"], "give --noise Q_STD,QD_STD"),
    (gradient_check, ["--step", "0"], "--step"),
    (gradient_check, ["--pieces", "0"], "--pieces"),
    (tune_gains, ["--steps", "0"], "--steps"),
    (tune_gains, ["--tune", "ki"], "--tune"),
    (tune_gains, NAN_STRAIN, "--strain"),
    (bench_regulation, ["--repeat", "0"], "--repeat"),
    (bench_compile, ["--pieces", "1"], "--pieces must be >= 2"),
    (bench_compile, ["--cases", "lqr"], "--cases"),
    (bench_stiff, ["--controller", "robust", "--kp", "2"], "--kp and --kd are PD's gains"),
    (bench_stiff, ["--hold", "zero"], "--hold"),
    (robust_box, ["--gain", "shape_from=bogus"], "shape_from must be one of"),
    (robust_box, ["--gain", "foo=1"], "got 'foo'"),
    (robust_box, ["--gain", "omega=fast"], "omega must be a number"),
    (robust_box, ["--gain", "ramp=-1"], "ramp must be a duration >= 0 s"),
    (robust_box, ["--gain", "omega=-1"], "omega must be a finite number > 0"),
    (robust_box, ["--gain", "zeta=-1"], "zeta must be a finite number >= 0"),
    (robust_box, ["--gain", "ki_fast=-1"], "ki_fast must be a finite number >= 0"),
    (robust_box, ["--gain", "gravity_margin=-0.5"], "gravity_margin must be a finite number"),
    (robust_box, ["--controller", "spt", "--gain", "tau=0"], "tau must be a finite number > 0"),
    (robust_box, ["--controller", "spt", "--gain", "omega=1"], "got 'omega'"),
]

#: The digital loop's options (digital.add_digital, digital.check_digital): h_f = 0.01 s in every
#: program's default configuration; a horizon of 1 s for the delay that is too long.
BAD_DIGITAL = [
    (["--noise=-1e-4,0"], "--noise must be two finite numbers >= 0"),
    (["--noise", "nan,1e-3"], "--noise must be two finite numbers >= 0"),
    (["--noise", "1e-4"], "got '1e-4'"),
    (["--delay", "0.015"], "--delay must be a whole number >= 0 of fast periods (h_fast = 0.01 s)"),
    (["--t1", "1", "--delay", "1"], "--delay must be shorter than the horizon (t1 = 1 s)"),
    (["--noise-seed", "-1"], "--noise-seed must be an integer >= 0, got '-1'"),
    (["--u-max", "0"], "--u-max must be a finite number > 0, got '0'"),
    (["--noise", "1e-4,1e-3", "--floor=-1e-3"], "--floor must be a finite number >= 0"),
    (["--floor", "1e-3"], "--floor widens the settling band for measurement noise: it needs "
                          "--noise"),
]
#: The programs and the options they take (tendon_arm and noise_delay: no --u-max, the
#: actuators and the table bound the torques).
DIGITAL = [(m, argv, expected) for m in (two_axis, five_axis, robustness, robust_box,
                                         tendon_arm, noise_delay)
           for argv, expected in BAD_DIGITAL
           if not (argv[0] == "--u-max" and m in (tendon_arm, noise_delay))
           and not (argv == ["--floor", "1e-3"] and m is noise_delay)]  # noise by default
BAD += DIGITAL + [
    (tendon_arm, ["--u-max", "10"], "unrecognized arguments: --u-max"),
    (robust_box, ["--spectral-radius", "--noise", "1e-4,1e-3"], "--noise does not apply"),
    (rates, ["--delays", "0", "-1"], "--delays: expected an integer >= 0, got '-1'"),
    (rates, ["--delays", "1.5"], "--delays: expected an integer >= 0, got '1.5'"),
    (rates, ["--noise", "1e-4,1e-3"], "unrecognized arguments: --noise"),
    (noise_delay, ["box", "--floor=nan"], "--floor must be a finite number >= 0"),
    (noise_delay, ["--estimator", "substeps=0.5"], "--estimator substeps must be an integer"),
    (noise_delay, ["--gain", "omega=-1"], "the robust controller's omega must be a finite number > 0"),
    (noise_delay, ["--gain", "kp=1"], "the robust controller's gains are"),
    (noise_delay, ["--gain", "ramp=2"], "--gain ramp: give the path with --ramp S"),
    (noise_delay, ["table", "--raw"], "--raw is box's regulator without its estimator"),
    (noise_delay, ["box", "--raw", "--predict"], "no --predict"),
    (noise_delay, ["box", "--estimator", "path_points=1", "--ramp", "2"], "path_points must be an integer >= 2"),
    (noise_delay, ["box", "--estimator", "path_points=5"], "give a path with --ramp S > 0"),
    (noise_delay, ["growth", "--experiment", "2"], "experiment 2's set point is not planar"),
    (noise_delay, ["--experiment", "3"], "argument --experiment: invalid choice: 3"),
    (noise_delay, ["--experiment", "2", "--ramp", "-1"], "--ramp must be >= 0 s, got -1"),
    (noise_delay, ["--gain", "omega=4", "--gain", "omega=5"], "--gain: 'omega' given twice"),
    (robust_box, ["--gain", "omega"], "--gain: expected KEY=VALUE, got 'omega'"),
]


def _one_error_line(capsys, module, argv, figures=False):
    with pytest.raises(SystemExit) as exc:
        module.main(argv + ["--no-cache"] + ([] if figures else ["--no-figures"]))
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "compiling" not in out  # found before anything compiled
    return lines[0]


@pytest.mark.parametrize("module, argv, expected", BAD,
                         ids=[f"{m.__name__.split('.')[-1]} {' '.join(a)}" for m, a, _ in BAD])
def test_bad_argument_is_one_line_and_exit_2(capsys, module, argv, expected):
    assert expected in _one_error_line(capsys, module, argv)


def test_missing_sweep_json_and_unwritable_outputs(capsys, tmp_path):
    missing = str(tmp_path / "none.json")
    assert "--sweep-json" in _one_error_line(capsys, tune_gains, ["--sweep-json", missing])
    not_json = tmp_path / "bad.json"
    not_json.write_text("{}")
    assert "no 'rows'" in _one_error_line(capsys, tune_gains, ["--sweep-json", str(not_json)])
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    target = str(blocker / "out.json")  # a folder inside a file: never writable
    for module in (two_axis, five_axis, sweep_gains, tune_gains, bench_regulation):
        assert "cannot write" in _one_error_line(capsys, module, ["--json", target])
    for module in (two_axis, sweep_gains, tune_gains):
        assert "cannot write" in _one_error_line(capsys, module, ["--out", str(blocker / "d")],
                                                 figures=True)


def test_key_values_parses_numbers_and_vectors():
    assert cli.key_values(["young=1e5", "tip_force=0,9,0"]) == {"young": 1e5,
                                                               "tip_force": (0.0, 9.0, 0.0)}
    with pytest.raises(cli.CliError, match="unknown key 'x'"):
        cli.key_values(["x=1"], allowed={"young"})


def test_digital_kwargs_are_simulate_s_keywords():
    """digital.add_digital's options, checked by digital.check_digital, as soro_spt.simulate's
    keywords (only those set) and their JSON record; nothing simulated."""
    import jax
    import jax.numpy as jnp

    import soro_spt

    ap = digital.add_digital(cli.parser("x", ""))
    a = ap.parse_args(["--noise", "1e-4,2e-3", "--noise-seed", "3", "--delay", "0.02",
                       "--u-max", "600", "--floor", "5e-3"])
    digital.check_digital(a, h_fast=0.01, t1=1.0)
    kw = digital.digital_kwargs(a)
    assert set(kw) == {"noise", "delay", "u_max"} and kw["delay"] == 0.02 and kw["u_max"] == 600.0
    noise = kw["noise"]
    assert isinstance(noise, soro_spt.Noise)
    assert float(noise.q_std) == 1e-4 and float(noise.qd_std) == 2e-3
    assert jnp.array_equal(jax.random.key_data(noise.key), jax.random.key_data(jax.random.key(3)))
    assert digital.digital_config(a) == dict(noise=[1e-4, 2e-3], noise_seed=3, delay=0.02,
                                         floor=5e-3, u_max=600.0)
    assert digital.settling_floor(a) == 5e-3  # the settling rule's, not a simulate keyword
    plain = ap.parse_args([])  # the defaults: an ideal loop, no keywords
    digital.check_digital(plain, h_fast=0.01, t1=1.0)
    assert digital.digital_kwargs(plain) == {}
    assert digital.digital_config(plain) == dict(noise=None, noise_seed=0, delay=0.0, floor=0.0,
                                             u_max=None)
    assert digital.settling_floor(plain) == 0.0
    nd = digital.add_digital(cli.parser("x", ""), noise_default=(1e-4, 1e-3), delay_default=0.01,
                         u_max=False).parse_args([])
    digital.check_digital(nd, h_fast=0.01, t1=1.0)
    assert set(digital.digital_kwargs(nd)) == {"noise", "delay"}
    assert "u_max" not in digital.digital_config(nd)


def test_check_schedule():
    cli.check_schedule(10.0, 0.01, 10)
    cli.check_schedule(0.3, 0.1, 3)
    with pytest.raises(cli.CliError, match="whole number"):
        cli.check_schedule(0.25, 0.01, 10)


def test_fmt_and_table_use_three_digits():
    assert cli.fmt(0.29503356405599696) == "0.295" and cli.fmt(1234.5) == "1230"
    assert cli.fmt(185256.0) == "185000" and cli.fmt(2.6e7) == "2.6e+07"
    assert cli.fmt(None) == "-" and cli.fmt(float("nan")) == "-" and cli.fmt(12) == "12"
    text = cli.table([{"a": "spt", "b": 1234.5678}, {"a": "pd", "b": None}],
                     [("a", "ctrl"), ("b", "value")])
    lines = text.splitlines()
    assert lines[2].split() == ["spt", "1230"] and lines[3].split() == ["pd", "-"]
    assert len({len(line) for line in lines}) == 1  # aligned


def test_write_json_schema_and_nonfinite(tmp_path):
    path = tmp_path / "r.json"
    records.write_json(str(path), experiment="x", command="python -m x", config={"t1": 1.0},
                       rows=[{"settling_time": float("nan"), "final_error": np.float64(2.0)}])
    d = json.loads(path.read_text())
    assert d["schema"] == records.SCHEMA and d["experiment"] == "x"
    assert d["rows"] == [{"settling_time": None, "final_error": 2.0}]
    assert set(d["units"]) == {"settling_time", "final_error"}
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]


def _run(code, env=None):
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, **(env or {})))


def test_subprocess_exit_status_and_single_line():
    p = subprocess.run([sys.executable, "-m", "experiments.two_axis", "--model", "young=-1",
                        "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0] == "error: --model: Arm.young must be > 0, got -1.0"


def test_help_imports_no_jax():
    code = """
import sys
from experiments import (compare_pd, five_axis, gradient_check, noise_delay, rates,
                         robust_box, robustness, sweep_gains, tendon_arm, tune_gains, two_axis,
                         validate_model)
from benchmarks import bench_compile, bench_regulation
# importing a program must not start JAX either: start_jax sets what must come first
# (the XLA flags, host devices, equinox's error mode)
for m in (compare_pd, five_axis, gradient_check, noise_delay, rates, robust_box, robustness,
          sweep_gains, tendon_arm, tune_gains, two_axis, validate_model, bench_regulation,
          bench_compile):
    try:
        m.main(["--help"])
    except SystemExit as e:
        assert e.code == 0, (m, e.code)
print("jax imported" if "jax" in sys.modules else "no jax")
"""
    p = _run(code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "no jax"
    for flag in ("--quick", "--json", "--out", "--no-figures", "--no-cache", "--fast-loops"):
        assert flag in p.stdout


def test_float32_warning_once_in_a_process_without_x64():
    code = """
import json, warnings
import jax.numpy as jnp
import soro_spt
arm = soro_spt.paper_arm(2)
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    try:  # warns before the bad horizon is refused: nothing is traced or compiled
        soro_spt.simulate(arm, soro_spt.PDController(1.0, 1.0),
                          soro_spt.SetPoint.uniform(2, [0, 0, 0, 1, 0, 0]), t1=-1.0)
    except ValueError:
        pass
    first = [str(x.message) for x in w if issubclass(x.category, UserWarning)]
    soro_spt.forward_dynamics(arm, soro_spt.rest_strain(arm), jnp.zeros(12))
    total = [str(x.message) for x in w if issubclass(x.category, UserWarning)]
print(json.dumps([first, total]))
"""
    p = _run(code, env={"JAX_ENABLE_X64": "0"})
    assert p.returncode == 0, p.stderr
    first, total = json.loads(p.stdout.strip().splitlines()[-1])
    assert len(first) == 1 and first == total  # once, by simulate; not again by the dynamics
    assert "float32" in first[0] and "jax_enable_x64" in first[0]


def test_warn_if_float32_warns_once_and_only_for_narrow_floats(monkeypatch):
    monkeypatch.setattr(precision, "_warned", False)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        precision.warn_if_float32(np.zeros(3))  # float64: silent
        precision.warn_if_float32(np.zeros(3, np.int32))  # not a float: silent
        assert not w
        precision.warn_if_float32(np.zeros(3, np.float32))
        precision.warn_if_float32(np.zeros(3, np.float16))
    assert len(w) == 1 and issubclass(w[0].category, UserWarning)
    assert "jax_enable_x64" in str(w[0].message)


def test_an_entry_point_keeps_the_cache_folder_the_process_has(tmp_path, monkeypatch):
    """``main(argv)`` called in a process that has a compilation cache already (a test
    session, a notebook) keeps its folder: the folder is part of every program's cache
    key, so moving it would make later programs miss the cache. Without one it sets the
    user's (``$XDG_CACHE_HOME/soro_spt/jax``)."""
    import argparse

    import jax

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = {name: getattr(jax.config, name) for name in names}
    mine = str(tmp_path / "mine")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    try:
        jax.config.update("jax_compilation_cache_dir", mine)
        runtime._configure(jax, argparse.Namespace(no_cache=False))
        assert jax.config.jax_compilation_cache_dir == mine
        jax.config.update("jax_compilation_cache_dir", None)
        runtime._configure(jax, argparse.Namespace(no_cache=False))
        assert jax.config.jax_compilation_cache_dir == runtime.cache_dir()
        assert runtime.cache_dir().startswith(str(tmp_path / "xdg"))
    finally:
        for name, value in before.items():
            jax.config.update(name, value)


def test_tendon_arm_model_keys_are_the_library_s():
    from soro_spt.analysis import ACTUATED_PARAMETERS

    assert tendon_arm.MODEL_KEYS == ACTUATED_PARAMETERS


def test_the_programs_name_the_registered_controllers():
    """cli.CONTROLLER_NAMES (parsers run before JAX starts) is the registry's list."""
    from experiments import cli
    from soro_spt.control import registry

    assert list(cli.CONTROLLER_NAMES) == registry.names()


def test_the_sweep_turns_the_fast_loops_on_by_default_and_others_do_not():
    from experiments import cli, sweep_gains

    assert sweep_gains._parse([]).fast_loops is True
    assert sweep_gains._parse(["--no-fast-loops"]).fast_loops is False
    assert cli.parser("x", "").parse_args([]).fast_loops is False
    assert cli.parser("x", "").parse_args(["--fast-loops"]).fast_loops is True
