"""Tendons and chambers: their geometry, statics and the closed loop with few bounded efforts.

Physics checks: the exact arc of one tendon at every N; ``B = c (dl/dq)^T`` against
``jax.jacfwd`` of the lengths; conservation of ``KE + PE + sum T l`` with constant
tensions and no dissipation; inverse statics recovering known efforts; the implicit
derivative of the actuated equilibrium against central differences; the energy of
:class:`EnergyShaping` not increasing along a sampled loop.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import soro_spt as ss
from soro_spt.actuation import Actuation, Chamber, Tendon, bounded_lstsq, efforts_for_shape
from soro_spt.control import Controller


def _unloaded(n):
    return ss.dcm_arm(n, tip_force=(0.0, 0.0, 0.0), fluid_density=0.0)


@pytest.mark.parametrize("n", [1, 3, 6])
def test_one_tendon_gives_the_exact_arc_at_every_n(n):
    arm = _unloaded(n)
    T, d = 2.0, np.array([0.03, -0.05])
    q = ss.equilibrium(arm, actuation=Actuation([Tendon(d)]), efforts=jnp.array([T]))
    EJ, EA = float(arm.young * arm.second_moment), float(arm.young * arm.area)
    expected = np.array([0.0, -T * d[1] / EJ, T * d[0] / EJ, 1 - T / EA, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(q).reshape(n, 6), np.tile(expected, (n, 1)),
                               rtol=1e-12, atol=1e-14)
    # the tip of the arc: a tendon at +y bends the arm toward +y, one at -z toward -z
    tip = np.asarray(ss.tip_pose(arm, q)[:3, 3])
    assert tip[1] > 0 and tip[2] < 0


def test_chamber_bends_away_and_stretches():
    arm = _unloaded(2)
    p, A, d = 2e3, 1e-3, np.array([0.05, 0.0])
    q = ss.equilibrium(arm, actuation=Actuation([Chamber(d, A)]), efforts=jnp.array([p]))
    EJ, EA = float(arm.young * arm.second_moment), float(arm.young * arm.area)
    xi = np.asarray(q).reshape(2, 6)
    np.testing.assert_allclose(xi[:, 2], -p * A * d[0] / EJ, rtol=1e-12)
    np.testing.assert_allclose(xi[:, 3], 1 + p * A / EA, rtol=1e-12)
    assert float(ss.tip_pose(arm, q)[1, 3]) < 0


def _mixed_actuation():
    converging = np.array([[[0.05, 0.0], [0.03, 0.01]], [[0.03, 0.01], [0.02, 0.02]]])
    return Actuation([
        Tendon((0.04, 0.02)),
        Tendon([[0.0, 0.06], [0.01, 0.05]], pieces=(0, 1)),
        Tendon(converging, pieces=(1, 2)),
        Chamber((-0.05, 0.0), 2e-3, pieces=(2, 2)),
    ])


def test_one_point_rule_is_exact_for_offsets_constant_in_each_piece():
    from soro_spt.actuation.routing import path_lengths_and_gradients

    arm, act = ss.tendon_arm(3)
    q = ss.rest_strain(arm) + 0.4 * jax.random.normal(jax.random.PRNGKey(5), (arm.dof,))
    offsets, mask, _ = act._paths(arm)
    one = path_lengths_and_gradients(arm, q, offsets, mask, constant=True)
    full = path_lengths_and_gradients(arm, q, offsets, mask, constant=False)
    for a, b in zip(one, full):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-16)


def test_matrix_is_the_scaled_length_gradient():
    arm = ss.paper_arm(3)
    act = _mixed_actuation()
    q = ss.rest_strain(arm) + 0.3 * jax.random.normal(jax.random.PRNGKey(3), (arm.dof,))
    J = jax.jacfwd(lambda q: act.lengths(arm, q))(q)
    B = act.matrix(arm, q)
    scale = np.array([-1.0, -1.0, -1.0, 2e-3])
    np.testing.assert_allclose(np.asarray(B), np.asarray(J).T * scale, rtol=1e-12, atol=1e-15)
    # zero outside each span
    assert np.all(np.asarray(B)[12:, 1] == 0) and np.all(np.asarray(B)[:6, 2] == 0)
    # lengths at the straight rod: the span's length, plus the converging path's slope
    l0 = np.asarray(act.lengths(arm, ss.rest_strain(arm)))
    L = float(arm.lengths[0])
    slope = np.hypot(0.02, 0.01) / L, np.hypot(0.01, 0.01) / L
    expected2 = L * (np.sqrt(1 + slope[0] ** 2) + np.sqrt(1 + slope[1] ** 2))
    np.testing.assert_allclose(l0, [3 * L, 2 * L, expected2, L], rtol=1e-12)


class _ConstantEfforts(Controller):
    """Writes the same efforts at every sample (a test plant input)."""

    efforts: jax.Array
    commands = "efforts"

    def check(self, arm):
        pass

    def init(self, terms, t, q, qd, ref):
        return None

    def sample_fast(self, terms, t, q, qd, ref, held):
        return None

    def torque(self, terms, q, qd, held):
        return self.efforts


def test_energy_with_constant_tensions_is_conserved():
    arm = ss.dcm_arm(3, viscosity=0.0, fluid_density=0.0, drag_normal=0.0,
                     gravity=(0.0, -9.81, 0.0))
    act = Actuation([Tendon((0.05, 0.0)), Tendon((0.0, -0.04), pieces=(0, 1))])
    a = jnp.array([3.0, 2.0])
    ref = ss.SetPoint(ss.rest_strain(arm))
    sol = ss.simulate(arm, _ConstantEfforts(a), ref, t1=0.5, h_fast=0.05, slow_every=1,
                      hold="torque", actuation=act, rtol=1e-10, atol=1e-12, max_steps=20000)
    total = np.array([float(ss.energy(arm, q, qd) + act.potential(arm, q, a))
                      for q, qd in zip(sol.q[::2], sol.qd[::2])])
    kinetic = np.array([float(ss.kinetic_energy(arm, q, qd)) for q, qd in zip(sol.q, sol.qd)])
    assert kinetic.max() > 1e-3  # it moves
    assert np.ptp(total) < 1e-7 * kinetic.max()


def test_efforts_for_shape_recovers_known_efforts():
    arm, act = ss.tendon_arm(4)
    a = jnp.array([12.0, 30.0, 0.0, 5.0, 20.0, 3.0, 0.0, 9.0])
    q = ss.equilibrium(arm, actuation=act, efforts=a)
    B = np.asarray(act.matrix(arm, q))
    assert np.linalg.matrix_rank(B) == act.size
    found = efforts_for_shape(arm, act, q)
    np.testing.assert_allclose(np.asarray(found.efforts), np.asarray(a), rtol=0,
                               atol=1e-8 * float(jnp.max(a)))
    assert float(found.residual) < 1e-10
    # a shape no tension can hold (twisted): the residual says how much is missing
    twisted = q.at[0].add(0.5)
    miss = efforts_for_shape(arm, act, twisted)
    assert float(miss.residual) > 0.1
    assert np.all(np.asarray(miss.efforts) >= 0)


def test_bounded_lstsq_matches_an_active_set_enumeration():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(9, 4)), rng.normal(size=9)
    lo, hi = np.array([0.0, -0.1, 0.0, -np.inf]), np.array([np.inf, 0.1, 0.2, np.inf])
    fit = bounded_lstsq(jnp.asarray(A), jnp.asarray(b), jnp.asarray(lo), jnp.asarray(hi))
    # brute force: every assignment of each variable to free / lower / upper
    best = np.inf
    import itertools
    for states in itertools.product(range(3), repeat=4):
        fixed = {i: (lo[i] if s == 1 else hi[i]) for i, s in enumerate(states) if s}
        if any(not np.isfinite(v) for v in fixed.values()):
            continue
        x = np.zeros(4)
        for i, v in fixed.items():
            x[i] = v
        free = [i for i in range(4) if i not in fixed]
        if free:
            x[free] = np.linalg.lstsq(A[:, free], b - A @ x, rcond=None)[0]
        if np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12):
            best = min(best, float(np.sum((A @ x - b) ** 2)))
    cost = float(np.sum(np.asarray(fit.residual) ** 2))
    assert cost == pytest.approx(best, rel=1e-12)


def test_actuated_equilibrium_derivative_matches_differences():
    arm, act = ss.tendon_arm(2, sections=1, per_section=3)
    a = jnp.array([20.0, 10.0, 5.0])
    direction = jnp.array([1.0, -2.0, 0.5])
    f = lambda s: ss.equilibrium(arm, actuation=act, efforts=a + s * direction)  # noqa: E731
    _, tangent = jax.jvp(f, (0.0,), (1.0,))
    h = 1e-4
    difference = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(difference), rtol=1e-6,
                               atol=1e-9)
    # and in the routing offset
    g = lambda s: ss.equilibrium(  # noqa: E731
        arm, actuation=eqx.tree_at(lambda x: x.actuators[0].offset, act,
                                   act.actuators[0].offset * (1 + s)), efforts=a)
    _, tangent = jax.jvp(g, (0.0,), (1.0,))
    np.testing.assert_allclose(np.asarray(tangent), np.asarray((g(h) - g(-h)) / (2 * h)),
                               rtol=1e-6, atol=1e-9)


def test_energy_shaping_energy_decreases_along_the_sampled_loop():
    arm, act = ss.tendon_arm(3, sections=1, per_section=4)
    target = ss.SetPoint.from_efforts(arm, act, jnp.array([40.0, 15.0, 10.0, 25.0]))
    q0 = ss.equilibrium(arm)
    sol = ss.simulate(arm, ss.EnergyShaping(kp=1000.0, kd=100.0), target, t1=3.0, h_fast=0.01,
                      slow_every=10, hold="torque", actuation=act, q0=q0)
    V = np.asarray(sol.records["V"])
    assert np.all(np.asarray(sol.records["clipped_efforts"]) == 0)  # the argument's premise
    assert V[-1] < V[0] - 1.0
    # held efforts: V may rise by the zero-order hold's error only
    assert np.max(np.diff(V)) < 1e-6 * (V[0] - V[-1])
    e0, e1 = (np.max(np.abs(np.asarray(sol.q[k]) - np.asarray(target.q))) for k in (0, -1))
    assert e1 < 0.25 * e0


def test_allocation_reproduces_a_producible_command():
    arm, act = ss.tendon_arm(2, sections=1, per_section=3)
    q = ss.rest_strain(arm) + 0.05
    a0 = jnp.array([3.0, 0.0, 7.0])
    u = act.forces(arm, q, a0)
    terms = ss.ModelTerms(arm, q, jnp.zeros_like(q), act)
    a, missing = ss.Allocated(ss.PDController(1.0, 1.0)).allocate(terms, u)
    np.testing.assert_allclose(np.asarray(a), np.asarray(a0), atol=1e-9)
    assert float(missing) < 1e-10
    # tendons only compress the arm: a pure stretch command gets no tension and is missed
    stretch = jnp.zeros_like(q).at[3::6].set(10.0)
    a, missing = ss.Allocated(ss.PDController(1.0, 1.0)).allocate(terms, stretch)
    np.testing.assert_allclose(np.asarray(a), 0.0, atol=1e-9)
    assert float(missing) == pytest.approx(1.0, abs=1e-9)


# ---- bad input: clear errors before anything compiles


def test_bad_routing_and_bounds_are_refused():
    with pytest.raises(ValueError, match="Tendon.offset must be finite"):
        Tendon((np.nan, 0.0))
    with pytest.raises(ValueError, match="Tendon.offset must have shape"):
        Tendon((0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="first <= last"):
        Tendon((0.1, 0.0), pieces=(3, 1))
    with pytest.raises(ValueError, match="Chamber.area must be > 0"):
        Chamber((0.1, 0.0), -1.0)
    with pytest.raises(ValueError, match="Chamber.area must be finite"):
        Chamber((0.1, 0.0), np.inf)
    with pytest.raises(ValueError, match=r"lower must be <= upper.*lower\[1\]=5 > upper\[1\]=2"):
        Actuation([Tendon((0.1, 0.0)), Tendon((0.0, 0.1))], lower=[0, 5], upper=[1, 2])
    arm = ss.paper_arm(3)
    with pytest.raises(ValueError, match="runs outside the arm"):
        ss.equilibrium(arm, actuation=Actuation([Tendon((0.1, 0.0), pieces=(0, 3))]),
                       efforts=jnp.ones(1))
    with pytest.raises(ValueError, match=r"efforts must have shape \(1,\)"):
        ss.equilibrium(arm, actuation=Actuation([Tendon((0.1, 0.0))]), efforts=jnp.ones(2))
    with pytest.raises(ValueError, match="actuation and efforts together"):
        ss.equilibrium(arm, efforts=jnp.ones(2))


def test_controllers_and_actuation_must_fit():
    arm, act = ss.tendon_arm(2, sections=1, per_section=3)
    ref = ss.SetPoint(ss.rest_strain(arm))
    with pytest.raises(ValueError, match=r"full actuation.*Allocated\(PDController"):
        ss.simulate(arm, ss.PDController(1.0, 1.0), ref, t1=0.1, hold="torque", actuation=act)
    with pytest.raises(ValueError, match="hold='torque'"):
        ss.simulate(arm, ss.ActuatorPID(kp=1.0, kd=1.0), ref, t1=0.1, actuation=act)
    with pytest.raises(ValueError, match="commands actuator efforts: pass actuation="):
        ss.simulate(arm, ss.ActuatorPID(kp=1.0, kd=1.0), ref, t1=0.1, hold="torque")
    with pytest.raises(ValueError, match="ActuatorPID.kp has 2 gains, the actuation 3"):
        ss.simulate(arm, ss.ActuatorPID(kp=[1.0, 2.0], kd=1.0), ref, t1=0.1, hold="torque",
                    actuation=act)
    with pytest.raises(ValueError, match="ActuatorPID.kd must be finite and >= 0"):
        ss.ActuatorPID(kp=1.0, kd=-1.0)
    with pytest.raises(ValueError, match="u_max does not apply"):
        ss.simulate(arm, ss.ActuatorPID(kp=1.0, kd=1.0), ref, t1=0.1, hold="torque",
                    actuation=act, u_max=10.0)


@pytest.mark.slow
def test_tendon_statics_converge_to_the_continuum_rod():
    """With weight, tip load and a tendon ending mid-arm, the PCS equilibrium's tip
    converges at O(1/N^2) to the continuum Cosserat rod with tendons
    (:mod:`soro_spt.oracles.tendon_rod`)."""
    from soro_spt.oracles.tendon_rod import Tendon as RodTendon
    from soro_spt.oracles.tendon_rod import tendon_rod_statics

    offset, tension = np.array([0.06, 0.03]), 30.0
    rod = tendon_rod_statics(ss.paper_arm(2), [RodTendon(offset, 0, tension)])
    errors = []
    for n in (4, 8, 16):
        arm = ss.paper_arm(n)
        act = Actuation([Tendon(offset, pieces=(0, n // 2 - 1))])
        q = ss.equilibrium(arm, actuation=act, efforts=jnp.array([tension]))
        errors.append(np.linalg.norm(np.asarray(ss.tip_pose(arm, q)[:3, 3])
                                     - np.asarray(rod.tip_position)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    # second order, approached from below (measured 3.19, 3.72)
    assert ratios[0] > 3.0 and ratios[1] > ratios[0] and 3.5 < ratios[1] < 4.5, (errors, ratios)


@pytest.mark.slow
def test_actuator_pid_gains_tune_through_the_closed_loop():
    """``soro_spt.tune`` lowers the tracking cost of ActuatorPID on a reachable target,
    its first gradient checked against central differences (``check=True`` raises on a
    mismatch)."""
    arm, act = ss.tendon_arm(2, sections=1, per_section=3)
    target = ss.SetPoint.from_efforts(arm, act, jnp.array([30.0, 10.0, 20.0]))
    q0 = ss.equilibrium(arm)

    def cost(g):
        sol = ss.simulate(arm, ss.ActuatorPID(kp=g["kp"], kd=g["kd"], ki=g["ki"]), target,
                          t1=1.0, h_fast=0.02, slow_every=5, hold="torque", actuation=act,
                          q0=q0, differentiation="forward")
        return ss.cost(sol, target)

    from soro_spt.tune import tune

    result = tune(cost, dict(kp=500.0, kd=50.0, ki=100.0), steps=6, learning_rate=0.2,
                     mode="forward", check=True, check_tolerance=1e-4)
    assert result.costs[result.best] < 0.9 * result.costs[0]


def test_lqr_loop_follows_its_sampled_linearisation():
    """Near its target the simulated loop of ActuatorLQR (efforts held 20 ms) is the
    designed linear map ``x_{k+1} = (A_d - B_d K) x_k``, whose spectral radius is < 1."""
    arm, act = ss.tendon_arm(2, sections=1, per_section=4)
    target = ss.SetPoint.from_efforts(arm, act, jnp.array([30.0, 10.0, 20.0, 15.0]))
    h = 0.02
    ctrl = ss.ActuatorLQR.design(arm, act, target.q, h)
    F = ctrl.closed_loop(arm, act, h)
    assert np.max(np.abs(np.linalg.eigvals(F))) < 1
    dq = 1e-4 * jax.random.normal(jax.random.PRNGKey(0), (arm.dof,))
    sol = ss.simulate(arm, ctrl, target, t1=0.4, h_fast=h, slow_every=1, hold="torque",
                      actuation=act, q0=target.q + dq, rtol=1e-10, atol=1e-12)
    x = np.concatenate([np.asarray(dq), np.zeros(arm.dof)])
    predicted = [x]
    for _ in range(len(sol.ts) - 1):
        predicted.append(F @ predicted[-1])
    simulated = np.concatenate([np.asarray(sol.q) - np.asarray(target.q), np.asarray(sol.qd)], 1)
    gap = np.max(np.abs(simulated - np.array(predicted)), 1)
    size = np.max(np.abs(np.array(predicted)), 1)
    assert np.all(gap <= 1e-2 * np.max(size))  # second order in the 1e-4 perturbation


@pytest.mark.slow
def test_actuated_batch_reports_each_target():
    """One compiled batch of runs to reachable targets, per-target designs stacked: the
    batch's numbers are those of each run alone, and the LQR brings every tip closer."""
    from soro_spt.analysis import actuated_batch, random_efforts, reachable_targets

    arm, act = ss.tendon_arm(2, sections=1, per_section=4)
    targets = reachable_targets(arm, act, random_efforts(act, 2, seed=3, scale=40.0))
    designs = [ss.ActuatorLQR.design(arm, act, q, 0.02) for q in targets]
    out, qs, us = actuated_batch(arm, act, designs, targets, t1=1.0, h_fast=0.02,
                                 slow_every=5)
    q0 = ss.equilibrium(arm)
    for k, q_t in enumerate(targets):
        alone = ss.simulate(arm, designs[k], ss.SetPoint(q_t), t1=1.0, h_fast=0.02,
                            slow_every=5, hold="torque", actuation=act, q0=q0)
        np.testing.assert_allclose(qs[k], np.asarray(alone.q), rtol=1e-9, atol=1e-12)
        start = np.linalg.norm(np.asarray(ss.tip_pose(arm, q0)[:3, 3] - ss.tip_pose(arm, q_t)[:3, 3]))
        assert out["status"][k] == 0 and out["tip_error"][k] < 0.5 * start
        assert out["min_effort"][k] >= 0


@pytest.mark.slow
def test_estimator_predicts_the_delay_away_for_a_law_that_commands_efforts():
    """Estimated around ActuatorLQR (efforts held 20 ms, two periods of delay, no noise,
    exact model): the wrapper commands efforts as its inner law does, its prediction
    applies them through the model's tendons, so the estimate the law reads is the
    plant's current state (to 1e-2 of what the delayed reading misses by) and the
    delayed, estimated loop is the undelayed one (to 1e-3 of its distance to the
    target)."""
    from soro_spt.control import Estimated

    arm, act = ss.tendon_arm(2, sections=1, per_section=4)
    target = ss.SetPoint.from_efforts(arm, act, jnp.array([30.0, 10.0, 20.0, 15.0]))
    h = 0.02
    lqr = ss.ActuatorLQR.design(arm, act, target.q, h)
    est = Estimated.design(lqr, arm, target, h_fast=h, delay=2 * h, q_std=1e-4, qd_std=1e-3,
                           substeps=20)
    assert est.commands == "efforts"
    with pytest.raises(ValueError, match="u_max is a torque saturation"):
        Estimated.design(lqr, arm, target, h_fast=h, q_std=1e-4, qd_std=1e-3, u_max=10.0)
    dq = 1e-2 * jax.random.normal(jax.random.PRNGKey(1), (arm.dof,))
    kw = dict(t1=2.0, h_fast=h, slow_every=1, hold="torque", actuation=act, q0=target.q + dq)
    sol = ss.simulate(arm, est, target, delay=2 * h, **kw)
    undelayed = ss.simulate(arm, lqr, target, **kw)
    q, e = np.asarray(sol.q)[:-1], np.asarray(sol.records["estimate_q"])
    late = np.abs(q[2:] - q[:-2]).max()
    assert 0 < np.abs(e - q).max() < 1e-2 * late
    off = np.abs(np.asarray(undelayed.q) - np.asarray(target.q)).max()
    assert np.abs(np.asarray(sol.q) - np.asarray(undelayed.q)).max() < 1e-3 * off


@pytest.mark.slow
def test_estimated_controllers_put_every_kind_of_law_behind_its_estimate():
    """analysis.estimated_controllers: per-target designs, one law for all targets and a
    law made at its target all become one Estimated per target (the filter designed at
    that target, one substep count for all, so they stack); the made law is made inside."""
    from soro_spt.analysis import estimated_controllers, random_efforts, reachable_targets
    from soro_spt.control import Estimated

    arm, act = ss.tendon_arm(2, sections=1, per_section=4)
    targets = reachable_targets(arm, act, random_efforts(act, 2, seed=3, scale=40.0))
    lqr = [ss.ActuatorLQR.design(arm, act, q, 0.02) for q in targets]
    laws = dict(lqr=lqr, pid=ss.ActuatorPID(kp=100.0, kd=10.0, ki=1.0),
                made=lambda q_t: ss.ActuatorLQR.design(arm, act, q_t, 0.02))
    kw = dict(h_fast=0.02, q_std=1e-4, qd_std=1e-3, delay=0.02)
    out = estimated_controllers(laws, targets, arm, **kw)
    for name in ("lqr", "pid"):
        assert len(out[name]) == len(targets)
        assert all(isinstance(e, Estimated) for e in out[name])
        assert len({e.substeps for e in out[name]}) == 1
        jax.tree.map(lambda *x: jnp.stack(x), *out[name])  # they stack
    for k, q in enumerate(targets):
        alone = Estimated.design(lqr[k], arm, ss.SetPoint(q), q_design=q,
                                 substeps=out["lqr"][k].substeps, **kw)
        np.testing.assert_allclose(out["lqr"][k].gain, alone.gain, rtol=1e-12, atol=1e-15)
        assert out["pid"][k].inner is laws["pid"]
    made = out["made"](targets[1])
    assert isinstance(made, Estimated) and isinstance(made.inner, ss.ActuatorLQR)
    np.testing.assert_allclose(made.gain, out["lqr"][1].gain, rtol=1e-12, atol=1e-15)
