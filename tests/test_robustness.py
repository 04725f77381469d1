"""experiments.robustness: the model-error members, the chunking, and the entry point on a
tiny configuration (one controller, 3 values per parameter, 0.2 s) through main(argv)."""

import json

import numpy as np
import pytest

from experiments import robustness


def test_help_says_what_quick_costs(capsys):
    with pytest.raises(SystemExit) as exc:
        robustness.main(["--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--quick" in out and "--json" in out and "--out" in out
    assert "3 values per parameter" in out and "no corners" in out and "4 s simulated" in out
    assert robustness.QUICK == dict(values=3, t1=4.0, corners=False)
    assert robustness.errors_axis(robustness.QUICK["values"]).tolist() == [-0.2, 0.0, 0.2]


def test_parameter_sets_and_chunks():
    axis = robustness.errors_axis(17)
    assert axis.size == 17 and axis.min() == -0.2 and axis.max() == 0.2 and 0.0 in axis
    sets = robustness.parameter_sets(17)
    assert set(sets) == set(robustness.PARAMETERS) | {robustness.EXACT_AND_CORNERS}
    d = sets["young"]["young"]
    # 0 is run once, in the exact-and-corners sweep, and shared by every curve
    assert d.size == 16 and d.min() == -0.2 and d.max() == 0.2 and 0.0 not in d
    assert not np.any(sets["young"]["density"])
    box = np.stack([sets[robustness.EXACT_AND_CORNERS][p] for p in robustness.PARAMETERS], 1)
    assert box.shape == (17, 4) and not np.any(box[0])
    corners = box[1:]
    assert len({tuple(np.sign(c)) for c in corners}) == 16
    np.testing.assert_allclose(np.abs(corners), [[0.2, 0.2, 0.1, 0.1]] * 16)
    # one chunk shape for all sweeps of a controller, a multiple of the devices
    assert robustness.chunk_size([16, 16, 16, 16, 17], 2) == 2
    assert robustness.chunk_size([16], 2) == 8
    assert robustness.chunk_size([5, 5, 5, 5, 16], 2) % 2 == 0


@pytest.mark.slow
def test_entry_point_tiny_and_resume(tmp_path, capsys):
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
