"""What the actuated experiments compute besides the batch of runs: their targets
(:func:`~soro_spt.analysis.actuated_targets`), their controllers designed on a model
(:func:`~soro_spt.analysis.actuated_controllers`), the tips the efforts reach
(:func:`~soro_spt.analysis.workspace_tips`) and a run's backbone figure
(:func:`~soro_spt.plotting.run_snapshots`). Small arms: 2 pieces, 3 tendons."""

import equinox as eqx
import jax
import numpy as np
import pytest

import soro_spt as ss
from helpers import actuated_setup
from soro_spt.analysis import (actuated_controllers, actuated_model, actuated_targets,
                               actuator_controllers, workspace_tips)
from soro_spt.dynamics import noncontrol_forces

EFFORTS = [20.0, 10.0, 5.0]


def _leaves(ctrl):
    return [np.asarray(x) for x in jax.tree.leaves(eqx.filter(ctrl, eqx.is_array))]


def test_targets_of_given_efforts_are_their_equilibria():
    arm, act = actuated_setup()
    names, q, skipped = actuated_targets(arm, act, efforts=EFFORTS)
    assert names == ["efforts"] and q.shape == (1, 6 * arm.num_pieces) and skipped == []
    residual = (noncontrol_forces(arm, q[0], np.zeros_like(q[0]))
                + act.forces(arm, q[0], np.asarray(EFFORTS))) / arm.stiffness
    assert float(np.max(np.abs(residual))) < 1e-9
    assert float(np.max(np.abs(q[0] - np.asarray(ss.equilibrium(arm))))) > 1e-3  # bent


def test_bad_targets_are_refused_naming_the_argument():
    arm, act = actuated_setup()
    with pytest.raises(ValueError, match="--target-efforts must have shape"):
        actuated_targets(arm, act, efforts=[1.0, 2.0], labels=dict(efforts="--target-efforts"))
    with pytest.raises(ValueError, match="no targets"):
        actuated_targets(arm, act, count=0, tip_count=0)


def test_random_targets_are_reproducible_by_seed():
    arm, act = actuated_setup()
    names, q, _ = actuated_targets(arm, act, count=2, seed=3)
    again = actuated_targets(arm, act, count=2, seed=3)[1]
    other = actuated_targets(arm, act, count=2, seed=4)[1]
    assert names == ["efforts 0", "efforts 1"]
    np.testing.assert_array_equal(q, again)
    assert float(np.max(np.abs(q - other))) > 1e-4
    assert float(np.max(np.abs(q[0] - q[1]))) > 1e-4


@pytest.mark.slow
def test_an_unreachable_tip_is_refused_and_a_reachable_one_is_reached():
    arm, act = actuated_setup()
    with pytest.raises(ValueError, match=r"--target-tip \[0.0, 5.0, 0.0\] is out of reach.*"
                                         r"m away"):
        actuated_targets(arm, act, tip=[0.0, 5.0, 0.0], labels=dict(tip="--target-tip"))
    q_e = actuated_targets(arm, act, efforts=EFFORTS)[1][0]
    tip = np.asarray(ss.tip_pose(arm, q_e)[:3, 3])
    names, q, _ = actuated_targets(arm, act, tip=tip)
    assert names == ["tip"]
    np.testing.assert_allclose(np.asarray(ss.tip_pose(arm, q[0])[:3, 3]), tip, atol=1e-6)


def test_controllers_designed_on_a_model_differ_from_the_exact_ones():
    arm, act = actuated_setup()
    q_t = actuated_targets(arm, act, efforts=EFFORTS)[1]
    partition = ss.Partition.proximal(arm.num_pieces, 1)
    names = ["robust", "spt", "pid"]
    exact = actuated_controllers(arm, act, names, q_t, partition=partition, h_fast=0.01)
    # (the shaping is the model's inertia and weight at the target: its density counts)
    model, model_act = actuated_model(arm.num_pieces, act, dict(density=0.1))
    wrong = actuated_controllers(arm, act, names, q_t, partition=partition, h_fast=0.01,
                                 model=model, model_actuation=model_act)
    assert list(exact) == names
    assert isinstance(exact["spt"], ss.Allocated) and isinstance(exact["pid"], ss.ActuatorPID)
    for a, b in zip(_leaves(exact["pid"]), _leaves(actuator_controllers(arm, act)["pid"])):
        np.testing.assert_array_equal(a, b)
    # the robust regulator: designed at each target, on the model it is given
    here, there = exact["robust"](q_t[0]), wrong["robust"](q_t[0])
    assert isinstance(here, ss.Allocated)
    assert any(a.shape == b.shape and not np.allclose(a, b)
               for a, b in zip(_leaves(here), _leaves(there)))
    with pytest.raises(ValueError, match="needs partition"):
        actuated_controllers(arm, act, ["spt"], q_t, h_fast=0.01)
    with pytest.raises(ValueError, match="controller must be one of"):
        actuated_controllers(arm, act, ["spt2"], q_t, partition=partition, h_fast=0.01)


@pytest.mark.slow
def test_lqr_is_designed_at_each_target_on_the_model():
    arm, act = actuated_setup()
    q_t = actuated_targets(arm, act, count=2, seed=0)[1]
    exact = actuated_controllers(arm, act, ["lqr"], q_t, h_fast=0.01, rho=0.1)["lqr"]
    model, model_act = actuated_model(arm.num_pieces, act, dict(young=0.2, offset_scale=0.1))
    wrong = actuated_controllers(arm, act, ["lqr"], q_t, h_fast=0.01, rho=0.1, model=model,
                                 model_actuation=model_act)["lqr"]
    alone = ss.ActuatorLQR.design(arm, act, q_t[1], 0.01, rho=0.1)
    assert len(exact) == len(wrong) == 2
    for a, b in zip(_leaves(exact[1]), _leaves(alone)):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(_leaves(exact[0])[0], _leaves(exact[1])[0])  # per target
    assert any(not np.allclose(a, b) for a, b in zip(_leaves(exact[1]), _leaves(wrong[1])))


def test_workspace_tips_are_the_tips_of_admissible_equilibria():
    arm, act = actuated_setup()
    q_t = actuated_targets(arm, act, count=2, seed=1)[1]
    tips, rest, target_tips = workspace_tips(arm, act, q_t, count=5, seed=2)
    assert tips.shape == (5, 3) and rest.shape[1] == 3 and target_tips.shape == (2, 3)
    np.testing.assert_allclose(target_tips[1], np.asarray(ss.tip_pose(arm, q_t[1])[:3, 3]),
                               atol=1e-12)
    np.testing.assert_allclose(rest[-1], np.asarray(ss.tip_pose(arm, ss.equilibrium(arm))[:3, 3]),
                               atol=1e-9)
    np.testing.assert_array_equal(tips, workspace_tips(arm, act, q_t, count=5, seed=2)[0])


def test_run_snapshots_draws_a_run_from_its_samples(tmp_path):
    from soro_spt import plotting

    arm, _ = actuated_setup()
    q0 = np.asarray(ss.equilibrium(arm))
    qs = np.stack([q0 * (1 + 0.1 * k) for k in range(4)])
    path = plotting.run_snapshots(arm, 0.5 * np.arange(4), qs, str(tmp_path / "s.png"),
                                  reference=ss.SetPoint(qs[-1]), title="run")
    assert (tmp_path / "s.png").stat().st_size > 1000 and path.endswith("s.png")


def test_a_target_is_reached_only_settled_with_its_tip_close():
    from soro_spt.analysis import TIP_LIMIT, target_reached

    row = dict(status=0, tip_error=0.5 * TIP_LIMIT, settling_time=3.0)
    assert target_reached(row)
    for bad in (dict(status=1), dict(tip_error=2 * TIP_LIMIT), dict(tip_error=None),
                dict(settling_time=None)):
        assert not target_reached(dict(row, **bad))
    assert target_reached(dict(row, tip_error=2 * TIP_LIMIT), tip_limit=3 * TIP_LIMIT)
