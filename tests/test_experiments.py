"""The experiment entry points: --help, --quick runs, JSON/Markdown/figures.

Run in-process through ``main(argv)`` so that compiled simulations are shared with
other tests of the same worker (executables are kept per configuration, until
tests/conftest.py lets a worker's programs go for memory).
"""

import json
import math

import pytest

from experiments import compare_pd, five_axis, robustness, sweep_gains, tune_gains, two_axis
from soro_spt.analysis import error_axis

ROW_KEYS = {"controller", "plant", "hold", "status", "settling_time", "final_error",
            "peak_torque"}


@pytest.mark.parametrize("module", [two_axis, five_axis, compare_pd, sweep_gains])
def test_help(module, capsys):
    with pytest.raises(SystemExit) as exc:
        module.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--quick" in out and "--json" in out and "--out" in out


def test_tune_figure_is_written(tmp_path):
    """The tuning figure from a tuning history (no closed loop run): a PNG with the cost,
    the fast gains and tau, written where asked."""
    import numpy as np

    from soro_spt.tune import TuneResult

    res = TuneResult(costs=np.array([3.0, 2.0, 1.5]),
                     gains={"kp": np.array([5.0, 6.0, 7.0]), "kd": np.array([0.5, 0.6, 0.7]),
                            "tau": np.array([1.0, 0.9, 0.8])},
                     grads={}, aux=None, final_gains={}, best=2, wall_time=0.0,
                     compile_time=0.0)
    from soro_spt import plotting

    path = plotting.tuning_history(res, str(tmp_path / "sub" / "tune_gains.png"))
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_two_axis_quick_writes_numbers_and_figures(tmp_path, capsys):
    path = tmp_path / "two_axis.json"
    two_axis.main(["--quick", "--no-cache", "--json", str(path), "--out", str(tmp_path)])
    d = json.loads(path.read_text())
    assert d["schema"] == 1 and d["experiment"] == "two_axis"
    (run,) = d["rows"]
    assert ROW_KEYS <= set(run) and run["plant"] == "full" and run["controller"] == "spt"
    assert run["status"] == 0 and run["settling_time"] < 10 and run["final_error"] < 1e-3
    assert run["peak_torque"] > 0 and d["units"]["settling_time"].startswith("s")
    assert d["config"]["pieces"] == 6 and d["config"]["kp"] == 5.0
    assert d["config"]["settling"] == {"band": 0.02, "min_dwell": 2.0, "floor_factor": 3.0}
    assert d["config"]["floor"] == 0.0 and d["config"]["noise"] is None
    for name in ("strains", "backbone", "lyapunov", "error"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    # (compile_time 0: the executable was compiled earlier in this process)
    assert run["compile_time"] == 0 or "compiling SPT on the full plant ..." in out
    # 3 significant digits in the table, no long floats anywhere in the output
    assert "5.84" in out and not any(len(tok) > 12 for tok in out.split() if tok[:1].isdigit())


@pytest.mark.slow
def test_five_axis_quick_settles(tmp_path):
    path = tmp_path / "five_axis.json"
    five_axis.main(["--quick", "--no-cache", "--no-figures", "--json", str(path)])
    d = json.loads(path.read_text())
    (run,) = d["rows"]
    assert d["config"]["pieces"] == 10 and d["config"]["fast"] == 6
    assert d["config"]["strain"][2] == pytest.approx(math.pi)
    # 2 % of the largest initial error (pi) is the band; 10 s ends well inside it.
    assert run["status"] == 0 and run["settling_time"] < 10 and run["final_error"] < 0.01 * math.pi


@pytest.mark.slow
def test_compare_pd_quick_table(tmp_path):
    path = tmp_path / "table.json"
    compare_pd.main(["--quick", "--json", str(path), "--out", str(tmp_path), "--pd-horizon", "1"])
    d = json.loads(path.read_text())
    rows = d["rows"]
    assert [(r["pieces"], r["fast"], r["slow"], r["controller"]) for r in rows] == [
        (6, 4, 2, "spt"), (6, 4, 2, "pd")]
    spt, pd = rows
    for r in rows:
        for key in ("settling_time", "final_error", "wall_time", "compile_time", "paper_time"):
            assert key in r
        assert r["compile_time"] >= 0 and r["final_error"] >= 0
    assert spt["paper_time"] == pytest.approx(18.01 * 60)
    assert pd["paper_time"] == pytest.approx(51.46 * 3600)
    assert spt["settling_time"] is not None and spt["settling_time"] < 10
    assert spt["final_error"] < 1e-3 and spt["wall_time_kind"] == "measured"
    # One simulated second of PD does not settle: extrapolated from the linearised loop.
    assert pd["settling_time"] is None and pd["wall_time_kind"] == "extrapolated"
    assert pd["settling_time_estimate"] > 10 and pd["wall_time"] > 0
    assert pd["slowest_mode"]["decay_rate"] > 0
    md = path.with_suffix(".md").read_text()
    assert "| 6 | 4 / 2 | SPT |" in md and "| 6 | 4 / 2 | PD |" in md and "51.46 h" in md
    assert (tmp_path / "wall_times.png").exists() and (tmp_path / "error_6.png").exists()


def test_robustness_help_says_what_quick_costs(capsys):
    with pytest.raises(SystemExit) as exc:
        robustness.main(["--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--quick" in out and "--json" in out and "--out" in out
    assert "3 values per parameter" in out and "no corners" in out and "4 s simulated" in out
    assert robustness.QUICK == dict(values=3, t1=4.0, corners=False)
    assert error_axis(robustness.QUICK["values"], robustness.SPAN).tolist() == [-0.2, 0.0, 0.2]


@pytest.mark.slow
def test_robustness_entry_point_tiny_and_resume(tmp_path, capsys):
    path = tmp_path / "robustness.json"
    argv = ["--controllers", "pd", "--values", "3", "--no-corners", "--t1", "0.2",
            "--no-progress", "--no-cache", "--json", str(path), "--out", str(tmp_path)]
    robustness.main(argv)
    d = json.loads(path.read_text())
    assert d["schema"] == 1 and d["experiment"] == "robustness"
    assert d["config"]["hold"] == "torque" and d["config"]["h_fast"] == 0.01
    rows = d["rows"]
    assert len(rows) == 12 and {r["parameter"] for r in rows} == set(robustness.PARAMETERS)
    for r in rows:
        assert {"controller", "parameter", "errors", "status", "final_error", "settling_time",
                "peak_torque"} <= set(r)
        assert set(r["errors"]) == set(robustness.PARAMETERS)
        others = [v for p, v in r["errors"].items() if p != r["parameter"]]
        assert others == [0.0, 0.0, 0.0]
        if r["status"] == 0:
            assert r["final_error"] is not None and r["peak_torque"] > 0
        else:
            assert r["final_error"] is None and r["settling_time"] is None
    # the exact-model run is on every parameter's curve
    zero = [r for r in rows if all(v == 0.0 for v in r["errors"].values())]
    assert sorted(r["parameter"] for r in zero) == sorted(robustness.PARAMETERS)
    outcome = lambda r: (r["status"], r["final_error"], r["peak_torque"])  # noqa: E731
    # PD's law has no viscosity in it: a wrong viscosity is the exact run, bit for bit;
    # a wrong stiffness changes the torques
    assert {outcome(r) for r in rows if r["parameter"] == "viscosity"} == {outcome(zero[0])}
    assert all(r["peak_torque"] != zero[0]["peak_torque"]
               for r in rows if r["parameter"] == "young" and r["errors"]["young"] != 0)
    for name in ("robustness.png",):
        assert (tmp_path / name).stat().st_size > 10_000
    # a re-run computes nothing: every member comes from the chunks in --out
    robustness.main(argv)
    d2 = json.loads(path.read_text())
    sweeps = d2["timings"]["pd"]["sweeps"]
    assert all(s["computed_members"] == [] for s in sweeps.values())
    assert d2["rows"] == rows


def test_experiments_make_the_robust_regulator_with_a_ramp():
    """paper.controller: a configuration's gains and set point into the registry
    (tests/test_registry.py: the registry; tests/test_scheduled.py: the regulator)."""
    from experiments import paper
    from soro_spt.control import RobustStrainRegulator, ScheduledStrainRegulator
    from soro_spt.partition import Partition

    small = dict(paper.EXPERIMENT_1, pieces=2, fast=1)
    part = Partition.proximal(2, 1)
    c = paper.controller("robust", small, part, ramp=2.0)
    assert isinstance(c, ScheduledStrainRegulator) and float(c.ramp) == 2.0
    assert type(paper.controller("robust", small, part)) is RobustStrainRegulator
    # A configuration's own default (experiment 2 ramps), overridden by a gain.
    c = paper.controller("robust", dict(small, robust_gains=dict(ramp=3.0)), part)
    assert float(c.ramp) == 3.0
    c = paper.controller("robust", dict(small, robust_gains=dict(ramp=3.0)), part, ramp=0.0)
    assert type(c) is RobustStrainRegulator
    with pytest.raises(ValueError, match="shape_from must be 'target'"):
        paper.controller("robust", small, part, ramp=2.0, shape_from="start")


def test_experiments_run_the_decomposed_plant_only_with_a_coupling():
    """two_axis.plants_for: the decomposed plant only for a controller with a partition
    and a fast/slow coupling (SPT), the full plant for the robust laws."""
    import soro_spt as S
    from experiments.two_axis import plants_for
    from soro_spt.control import RobustStrainRegulator, ScheduledStrainRegulator, SetPoint
    from soro_spt.partition import Partition

    arm, part = S.paper_arm(3, quadrature_points=2), Partition(3, fast=(0, 1), slow=(2,))
    q_d = SetPoint.uniform(3, [0.1, -0.2, 0.0, 1.05, 0.3, 0.0]).q
    spt = S.SPTController(part, S.FastBackstepping(5.0, 0.5))
    assert plants_for(spt) == ("full", "decomposed") and plants_for(spt, quick=True) == ("full",)
    for c in (ScheduledStrainRegulator.shaped(part, arm, q_d, ramp=0.6),
              RobustStrainRegulator.shaped(part, arm, q_d)):
        assert plants_for(c) == ("full",)
