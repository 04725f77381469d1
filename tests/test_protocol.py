"""The sampled-controller protocol, run over every controller (tests/helpers.py): what
the simulator relies on without knowing the law.

- the held pytree keeps its structure, shapes and dtypes through init and the samples
  (the closed loop carries it through ``lax`` loops and conds);
- the command has the declared shape (``commands``: a force on every strain, or one
  effort per actuator) and is finite;
- gains are array leaves: the same law with other gains (or designed on another model)
  has the same tree structure, so one compiled loop serves both, and a compiled sample
  is not traced again for new gains (slow: it compiles).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
from soro_spt.control import LinearFeedback
from soro_spt.terms import ModelTerms

FULL = helpers.full_force_controllers()
ACTUATED = helpers.actuated_controllers()
CASES = [(f"full-{n}", c, False) for n, c in FULL.items()] + \
        [(f"actuated-{n}", c, True) for n, c in ACTUATED.items()]


def _plant(actuated):
    if actuated:
        arm, act = helpers.actuated_setup()
    else:
        arm, act = helpers.setup()[0], None
    return arm, act


def _samples(ctrl, actuated, seed=0):
    """The held pytree after init, a slow and a fast sample, and a second fast sample at
    another state; and the commands written at both."""
    arm, act = _plant(actuated)
    ref = helpers.setup()[2]
    r = (ref.q, jnp.zeros_like(ref.q), jnp.zeros_like(ref.q))
    q0, qd0 = helpers.random_state(arm, 0.5, seed)
    q1, qd1 = helpers.random_state(arm, 1.0, seed + 1)
    ctrl.check(arm)
    if ctrl.commands == "efforts":
        ctrl.check_actuation(act)
    t0 = ModelTerms(arm, q0, qd0, act)
    held = [ctrl.init(t0, 0.0, q0, qd0, r)]
    held.append(ctrl.sample_slow(t0, 0.0, q0, qd0, r, held[-1]))
    held.append(ctrl.sample_fast(t0, 0.0, q0, qd0, r, held[-1]))
    u = [ctrl.held_torque(t0, q0, qd0, held[-1])]
    t1 = ModelTerms(arm, q1, qd1, act)
    held.append(ctrl.sample_fast(t1, 0.01, q1, qd1, r, held[-1]))
    u.append(ctrl.held_torque(t1, q1, qd1, held[-1]))
    u.append(ctrl.torque(t1, q1, qd1, held[-1]))
    return arm, act, held, u


def _signature(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, [(jnp.shape(x), jnp.result_type(x)) for x in leaves]


@pytest.mark.parametrize("label, ctrl, actuated", CASES, ids=[c[0] for c in CASES])
def test_the_held_state_keeps_its_structure_and_the_command_its_shape(label, ctrl, actuated):
    arm, act, held, u = _samples(ctrl, actuated)
    first = _signature(held[0])
    for h in held[1:]:
        assert _signature(h) == first
    size = act.size if ctrl.commands == "efforts" else 6 * arm.num_pieces
    for x in u:
        assert jnp.shape(x) == (size,) and bool(jnp.all(jnp.isfinite(x)))
    # the command depends on the state it was sampled at
    assert not np.allclose(np.asarray(u[0]), np.asarray(u[1]))


@pytest.mark.parametrize("label, ctrl, actuated", CASES, ids=[c[0] for c in CASES])
def test_the_declared_capabilities_are_what_the_law_does(label, ctrl, actuated):
    """``has_slow_layer``: the simulator calls sample_slow only when it is declared, so a
    law that acts there must say so (and one that does not, must not); ``decomposable``:
    a partition and a coupling of the partition's sizes."""
    from soro_spt.partition import Partition

    _, _, held, _ = _samples(ctrl, actuated)
    before, after = (jax.tree_util.tree_leaves(h) for h in held[:2])
    changed = any(not np.array_equal(np.asarray(x), np.asarray(y))
                  for x, y in zip(before, after))
    assert changed == ctrl.has_slow_layer
    if ctrl.decomposable:
        assert isinstance(ctrl.partition, Partition)
        qdd_s, qdd_f = ctrl.coupling(held[-1])
        assert jnp.shape(qdd_s) == (ctrl.partition.slow_dof,)
        assert jnp.shape(qdd_f) == (ctrl.partition.fast_dof,)
    else:
        with pytest.raises(NotImplementedError):
            ctrl.coupling(held[-1])


def test_the_two_rate_laws_with_a_coupling_are_the_decomposable_ones():
    assert {n for n, c in FULL.items() if c.decomposable} == {"spt", "ct"}
    assert {n for n, c in FULL.items() if c.has_slow_layer} == {"spt", "robust"}


@pytest.mark.parametrize("name", list(FULL))
def test_other_gains_are_other_leaves_of_the_same_tree(name):
    other = {"spt": dict(kp=2.0, kd=1.0, tau=0.5), "pd": dict(kp=2.0, kd=1.0),
             "ct": dict(kp=2.0, kd=1.0, tau=0.5), "robust": dict(omega=3.0, zeta=0.7)}[name]
    a, b = FULL[name], helpers.full_force_controllers(**{name: other})[name]
    sa, sb = (jax.tree_util.tree_structure(eqx.filter(c, eqx.is_array)) for c in (a, b))
    assert sa == sb
    la = jax.tree_util.tree_leaves(eqx.filter(a, eqx.is_array))
    lb = jax.tree_util.tree_leaves(eqx.filter(b, eqx.is_array))
    assert any(not np.allclose(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.mark.slow
def test_a_compiled_sample_is_traced_once_for_every_gain():
    traces = []

    @eqx.filter_jit
    def command(ctrl, q, qd, r):
        traces.append(type(ctrl).__name__)
        arm = helpers.setup()[0]
        terms = ModelTerms(arm, q, qd)
        held = ctrl.sample_fast(terms, 0.0, q, qd, r, ctrl.init(terms, 0.0, q, qd, r))
        return ctrl.held_torque(terms, q, qd, held)

    arm, _, ref = helpers.setup()
    r = (ref.q, jnp.zeros_like(ref.q), jnp.zeros_like(ref.q))
    q, qd = helpers.random_state(arm)
    for kp in (1.0, 2.0, 4.0):
        u = command(helpers.full_force_controllers(pd=dict(kp=kp))["pd"], q, qd, r)
        assert bool(jnp.all(jnp.isfinite(u)))
    assert traces == ["PDController"]


def test_a_slow_layer_must_be_declared():
    from soro_spt.control import Controller

    with pytest.raises(TypeError, match="Forgetful defines sample_slow: declare has_slow_layer"):
        class Forgetful(Controller):
            def sample_slow(self, terms, t, q, qd, ref, held):
                return held


@pytest.mark.parametrize("name", [n for n, c in FULL.items() if isinstance(c, LinearFeedback)])
def test_the_declared_linear_feedback_is_the_laws_rate_feedback(name):
    """``LinearFeedback.feedback_gains``, what the stiff solver treats implicitly, is the
    law's own: ``Kqd = -du/dqd`` of its torque at the state (its ``Kq`` also holds the
    compensation's slope, so only the rate part is an identity)."""
    ctrl = FULL[name]
    arm, _, held, _ = _samples(ctrl, False)
    q, qd = helpers.random_state(arm, 1.0, 3)
    _, Kqd = ctrl.feedback_gains(ModelTerms(arm, q, qd))
    dudqd = jax.jacfwd(lambda v: ctrl.torque(ModelTerms(arm, q, v), q, v, held[-1]))(qd)
    np.testing.assert_allclose(np.asarray(dudqd), -np.asarray(Kqd), rtol=1e-9, atol=1e-9)
