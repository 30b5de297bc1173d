"""XSRL's losses, accumulated gradients, reset rule, determinism (CPU)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from xsrl_jax.algos import xsrl

SPEC = xsrl.Spec(n_stack=3, action_dim=2)
CFG = xsrl.XSRLConfig(num_envs=4, pi_batch_size=16, min_pi_update=32, epoch_steps=64)


def _batch(seed: int, B=4):
    """A random batch (observations, next observations, states, actions, noise), float32, drawn by numpy
    (``jax.random`` compiles a program per shape)."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(size=(B, 64, 64, 9))
    o_next = np.clip(o + 0.1 * rng.standard_normal(o.shape), 0, 1)
    s = rng.standard_normal((B, CFG.state_dim))
    a = rng.uniform(-1, 1, (B, SPEC.action_dim))
    eps = rng.standard_normal((B, SPEC.action_dim))
    return tuple(jnp.asarray(x, jnp.float32) for x in (o, o_next, s, a, eps))


def test_schedule_follows_the_original():
    full = xsrl.XSRLConfig()  # 32 agents, two policies: 8 samplings of 16 agents every 64 steps, update every 512
    assert (full.agents_per_policy, full.n_pi_samples, full.pi_sampling, full.pi_update) == (16, 8, 64, 512)
    maxent = xsrl.algo_preset("xsrl_maxent")  # one policy: every 128 steps (the paper's k)
    assert (maxent.n_pi_samples, maxent.pi_sampling, maxent.pi_update) == (4, 128, 512)
    assert not xsrl.algo_preset("xsrl_random").uses_policy
    with pytest.raises(ValueError, match=r"unknown algo 'xsrl_full'.*xsrl_maxent"):
        xsrl.algo_preset("xsrl_full")


def test_next_frame_loss_units_and_decrease():
    nets = xsrl.make_nets(CFG, SPEC)
    st = xsrl.init(CFG, SPEC, jax.random.PRNGKey(0))
    o, o_next, s, a, _ = _batch(1)
    loss, s_next = xsrl.next_frame_loss(nets, st.phi, st.omega, o, s, a, o_next, 3)
    pred = jax.nn.sigmoid(nets.omega.apply(st.omega, s_next))
    manual = np.mean(np.sum((np.asarray(pred) - np.asarray(o_next)) ** 2, axis=(1, 2, 3))) / 3
    np.testing.assert_allclose(float(loss), manual, rtol=1e-5)
    assert s_next.shape == (4, CFG.state_dim)
    fast = dataclasses.replace(CFG, lr=1e-3)
    target = jnp.full_like(o_next, 0.2)  # a learnable fixed batch
    update = jax.jit(lambda st: xsrl.srl_update(nets, fast, 3, st, o, s, a, target))
    losses = []
    for _ in range(30):
        st, loss, _ = update(st)
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0], losses
    assert all(b < a for a, b in zip(losses[:5], losses[1:6])), losses


def test_accumulated_gradients_equal_the_gradient_of_the_summed_loss():
    """Sampling at three transitions inside one window = one backward through the sum of their terms."""
    nets = xsrl.make_nets(CFG, SPEC)
    st0 = xsrl.init(CFG, SPEC, jax.random.PRNGKey(2))
    st0 = st0.replace(phi_old=jax.tree.map(lambda x: x * 0.9, st0.phi))  # phi' != phi, so r_LPB is non-zero
    batches = [_batch(10 + i) for i in range(3)]
    st = st0
    sample = jax.jit(lambda st, b: xsrl.sample_intrinsic(nets, CFG, st, b[0], b[2], b[2] * 0.5, b[3], b[4]))
    for b in batches:
        st = sample(st, b)
    P, n = CFG.n_policies, CFG.agents_per_policy

    def total(pi, which):  # the same terms written directly, summed over the three samplings
        out = 0.0
        for o, _, s, a, eps in batches:
            s_next = s * 0.5
            a_hat = nets.inverse.apply(st0.iota, jnp.concatenate([s, s_next], -1))
            s_old = xsrl.phi_apply(nets, st0.phi_old, o, s, a)
            alpha = nets.alpha.apply(st0.phi["alpha"], o)
            for p in range(P):
                sl = slice(p * n, (p + 1) * n)
                pi_p = jax.tree.map(lambda x: x[p], pi)
                mu, ls = nets.policy.apply(pi_p, s[sl])
                a_th, logp = xsrl.tanh_gaussian(mu, ls, eps[sl])
                r_inv = jnp.sum((jax.lax.stop_gradient(a_hat[sl]) - a_th) ** 2) / n
                s_new = xsrl.phi_apply(nets, st0.phi, None, s[sl], a_th, alpha_out=alpha[sl])
                r_lpb = jnp.sum((s_old[sl] - s_new) ** 2) / n
                out += (CFG.w_inverse * r_inv + CFG.w_lpb * r_lpb) if which == "ext" else -jnp.mean(logp)
        return out

    for which, acc in (("ext", st.acc.g_ext), ("ent", st.acc.g_ent)):
        g = jax.grad(total)(st0.pi, which)
        for x, y in zip(jax.tree.leaves(acc), jax.tree.leaves(g)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=1e-6)

    def inv_total(iota):
        return sum(jnp.sum((nets.inverse.apply(iota, jnp.concatenate([s, s * 0.5], -1)) - a) ** 2) / 4
                   for _, _, s, a, _ in batches)

    g = jax.grad(inv_total)(st0.iota)
    for x, y in zip(jax.tree.leaves(st.acc.g_iota), jax.tree.leaves(g)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=1e-6)

    # the update applies them once, syncs phi' and zeroes the window
    st2, logs = xsrl.policy_update(nets, CFG, st, SPEC.action_dim)
    assert all(float(jnp.abs(x).max()) == 0 for x in jax.tree.leaves(st2.acc.g_ext))
    for x, y in zip(jax.tree.leaves(st2.phi_old), jax.tree.leaves(st.phi)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(logs["temperature"]) == pytest.approx(0.1)


def _run_rule(seq, keep_first_after=5):
    c = xsrl.ResetCounters(*(jnp.zeros((), jnp.int32),) * 4, jnp.zeros((), bool))
    events = []
    for r1, r2 in seq:
        c, ev, copy = xsrl.reset_decision(c, jnp.float32(r1), jnp.float32(r2), keep_first_after=keep_first_after)
        events.append((xsrl.EVENTS[int(ev)], bool(copy)))
    return c, events


def test_reset_rule_on_scripted_reward_sequences():
    # pi2 wins twice (beyond the 5 % margin) -> pi1 takes pi2 and pi2 is re-created
    c, ev = _run_rule([(1.0, 2.0), (1.0, 2.0)])
    assert ev == [("none", False), ("pi2_better", False)] and int(c.pi2_wins) == 0
    # within the margin: a tie; twice -> pi2 re-created
    _, ev = _run_rule([(1.0, 1.03), (1.0, 0.97)])
    assert ev[-1] == ("tie", False)
    # an interrupted streak restarts
    _, ev = _run_rule([(1.0, 2.0), (2.0, 1.0), (1.0, 2.0)])
    assert [e for e, _ in ev] == ["none", "none", "none"]
    # pi1 wins twice -> pi2 re-initialised; after five such events pi2 becomes a copy of pi1 (keep first)
    c, ev = _run_rule([(2.0, 1.0)] * 10)
    fired = [e for e in ev if e[0] != "none"]
    assert [e[0] for e in fired] == ["pi1_better"] * 5
    assert [e[1] for e in fired] == [False] * 4 + [True]
    assert bool(c.keep_first) and int(c.keep_first_count) == 5
    # under keep-first, ties stop counting; a pi2 win ends it
    c2, ev = _run_rule([(2.0, 1.0)] * 10 + [(1.0, 1.01)] * 3 + [(1.0, 2.0)] * 2)
    assert [e[0] for e in ev[10:13]] == ["none"] * 3
    assert ev[-1][0] == "pi2_better" and not bool(c2.keep_first)
    # negative rewards: the margin shrinks towards the better side as the original's x (1 - sign(x) 0.05)
    _, ev = _run_rule([(-1.0, -0.9), (-1.0, -0.9)])
    assert ev[-1][0] == "pi2_better"


def test_epoch_end_applies_the_reset():
    nets = xsrl.make_nets(CFG, SPEC)
    st = xsrl.init(CFG, SPEC, jax.random.PRNGKey(3))
    pi1 = jax.tree.map(lambda x: x[0], st.pi)
    pi2 = jax.tree.map(lambda x: x[1], st.pi)
    st = st.replace(epoch_r=jnp.array([1.0, 2.0]), epoch_updates=jnp.int32(1),
                    counters=st.counters.replace(pi2_wins=jnp.int32(1)))
    st2, logs = xsrl.epoch_end(nets, CFG, st, jax.random.PRNGKey(4))
    assert xsrl.EVENTS[int(logs["reset_event"])] == "pi2_better"
    new1 = jax.tree.map(lambda x: x[0], st2.pi)
    new2 = jax.tree.map(lambda x: x[1], st2.pi)
    for a, b in zip(jax.tree.leaves(new1), jax.tree.leaves(pi2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # pi1 <- pi2
    assert not all(np.array_equal(np.asarray(a), np.asarray(b))
                   for a, b in zip(jax.tree.leaves(new2), jax.tree.leaves(pi2)))  # pi2 re-created
    assert not all(np.array_equal(np.asarray(a), np.asarray(b))
                   for a, b in zip(jax.tree.leaves(new2), jax.tree.leaves(pi1)))
    assert float(st2.epoch_r.sum()) == 0.0


def test_actions_follow_their_policies_and_stay_in_bounds():
    nets = xsrl.make_nets(CFG, SPEC)
    st = xsrl.init(CFG, SPEC, jax.random.PRNGKey(5))
    s = jnp.zeros((4, CFG.state_dim))
    a, eps = xsrl.act(nets, CFG, st, s, jax.random.PRNGKey(6), SPEC.action_dim)
    assert a.shape == (4, 2) and bool(jnp.all(jnp.abs(a) < 1))
    mu, ls = nets.policy.apply(jax.tree.map(lambda x: x[1], st.pi), s[2:])
    np.testing.assert_allclose(np.asarray(a[2:]), np.asarray(jnp.tanh(mu + jnp.exp(ls) * eps[2:])), rtol=1e-6)
    rnd = xsrl.algo_preset("xsrl_random", num_envs=4)
    a, _ = xsrl.act(nets, rnd, st, s, jax.random.PRNGKey(6), SPEC.action_dim)
    assert bool(jnp.all(jnp.abs(a) <= 1))
