"""The experiment entry points: --help, --quick runs, JSON/Markdown/figures.

Run in-process through ``main(argv)`` so that compiled simulations are shared with
tests/test_simulate.py (executables are kept per configuration).
"""

import json
import math

import pytest

from experiments import compare_pd, five_axis, sweep_gains, tune_gains, two_axis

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
    path = tune_gains.figure(res, str(tmp_path / "sub" / "tune_gains.png"))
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
    assert d["config"]["settling"] == {"band": 0.02, "min_dwell": 2.0}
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
