"""XSRL as the original code runs it (spec 3, 4): state, initialisation and the jitted steps.

One training step = every agent takes one env step and (phi, omega) take one Adam step on the next-frame loss.
Every ``pi_sampling`` steps the intrinsic terms of the current transition are formed (inverse-model error, k-step
learning-progress bonus against the frozen copy phi', policy entropy) and their gradients accumulated; every
``pi_update`` steps the inverse model, the temperature and the policies take their Adam step and phi' <- phi. The
parameters these gradients differentiate are constant inside the window, so summing per-sampling gradients equals
the original's backward through its kept autograd graphs. Once per epoch the twin-policy reset rule runs.

Everything here is a pure function; :func:`xsrl_jax.algos.xsrl_epoch.make_epoch` fuses an epoch (env steps and
updates) into one ``lax.scan``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from xsrl_jax import nets as nw
from xsrl_jax.config import ALGOS, XSRLConfig, algo_preset  # noqa: F401 (xsrl.XSRLConfig, xsrl.algo_preset)
from xsrl_jax.algos.reset_rule import EVENTS, NONE, PI2_BETTER, ResetCounters, reset_decision  # noqa: F401 (EVENTS)

Params = Any


# ------------------------------------------------------------------------------------------------------------ state
@struct.dataclass
class Accum:
    """What a policy-update window accumulates (zeroed after each update)."""

    g_ext: Params  # sum of grads of w_I r_I + w_LPB r_LPB, per policy (stacked)
    g_ent: Params  # sum of grads of r_H, per policy
    g_iota: Params  # sum of grads of the inverse-model loss
    r_inv: jax.Array  # [P] sums over samplings of per-sampling means
    r_lpb: jax.Array  # [P]
    r_ent: jax.Array  # [P]
    loss_inv: jax.Array  # scalar


@struct.dataclass
class XSRLState:
    step: jax.Array  # env steps taken (int32)
    phi: Params  # {'alpha', 'beta', 'gamma'}
    omega: Params
    srl_opt: optax.OptState
    phi_old: Params  # phi', synced every pi_update steps
    iota: Params
    iota_opt: optax.OptState
    pi: Params  # stacked over policies: leading axis n_policies
    pi_opt: optax.OptState
    log_temp: jax.Array
    temp_opt: optax.OptState
    acc: Accum
    epoch_r: jax.Array  # [P] sum over the epoch's updates of R_i (w_I r_I/n + w_LPB r_LPB/n)
    epoch_updates: jax.Array
    counters: ResetCounters


Nets = nw.Networks


@dataclasses.dataclass(frozen=True)
class Spec:
    """What XSRL needs to know of an env."""

    n_stack: int
    action_dim: int
    image_size: int = 64


def make_nets(cfg: XSRLConfig, spec: Spec) -> Nets:
    S, A = cfg.state_dim, spec.action_dim
    return Nets(
        alpha=nw.Alpha(out=cfg.alpha_dim, init=cfg.init, impl=cfg.impl),
        beta=nw.MLP(hidden=tuple(cfg.beta_hidden), out=S + A, init=cfg.init),
        gamma=nw.MLP(hidden=(128, 512, 128), out=S, init=cfg.init),
        omega=nw.Omega(out_channels=3 * spec.n_stack, init=cfg.init, impl=cfg.impl),
        inverse=nw.MLP(hidden=(128, 512, 128), out=A, init=cfg.init),
        policy=nw.Policy(action_dim=A, init=cfg.init),
    )


def _optimizers(cfg: XSRLConfig):
    # spec 3.7: Adam everywhere with PyTorch's defaults (b1 0.9, b2 0.999, eps 1e-8), no decay, no clipping
    return optax.adam(cfg.lr), optax.adam(cfg.lr_explor), optax.adam(cfg.lr_temp)


def _zeros_like(tree):
    return jax.tree.map(jnp.zeros_like, tree)


def init_policy(nets: Nets, cfg: XSRLConfig, key: jax.Array) -> Params:
    return nets.policy.init(key, jnp.zeros((1, cfg.state_dim)))


def init(cfg: XSRLConfig, spec: Spec, key: jax.Array) -> XSRLState:
    """Fresh parameters and optimiser states."""
    nets = make_nets(cfg, spec)
    S, A, C = cfg.state_dim, spec.action_dim, 3 * spec.n_stack
    k = jax.random.split(key, 6)
    o = jnp.zeros((1, spec.image_size, spec.image_size, C))
    phi = {"alpha": nets.alpha.init(k[0], o), "beta": nets.beta.init(k[1], jnp.zeros((1, S + A))),
           "gamma": nets.gamma.init(k[2], jnp.zeros((1, cfg.alpha_dim + S + A)))}
    omega = nets.omega.init(k[3], jnp.zeros((1, S)))
    iota = nets.inverse.init(k[4], jnp.zeros((1, 2 * S)))
    pi = jax.vmap(lambda kk: init_policy(nets, cfg, kk))(jax.random.split(k[5], cfg.n_policies))
    srl_tx, ex_tx, temp_tx = _optimizers(cfg)
    log_temp = jnp.asarray(math.log(cfg.temp_init), jnp.float32)
    P = cfg.n_policies
    acc = Accum(g_ext=_zeros_like(pi), g_ent=_zeros_like(pi), g_iota=_zeros_like(iota), r_inv=jnp.zeros(P),
                r_lpb=jnp.zeros(P), r_ent=jnp.zeros(P), loss_inv=jnp.zeros(()))
    zero = jnp.zeros((), jnp.int32)
    return XSRLState(
        step=zero, phi=phi, omega=omega, srl_opt=srl_tx.init((phi, omega)), phi_old=phi, iota=iota,
        iota_opt=ex_tx.init(iota), pi=pi, pi_opt=jax.vmap(ex_tx.init)(pi), log_temp=log_temp,
        temp_opt=temp_tx.init(log_temp), acc=acc, epoch_r=jnp.zeros(P), epoch_updates=zero,
        counters=ResetCounters(zero, zero, zero, zero, jnp.zeros((), bool)))


# --------------------------------------------------------------------------------------------------- the model
def pixels_to_input(pixels: jax.Array) -> jax.Array:
    """uint8[B, C, H, W] (env layout) -> float32[B, H, W, C] in [0, 1] (network layout)."""
    return pixels.transpose(0, 2, 3, 1).astype(jnp.float32) / 255.0


def phi_apply(nets: Nets, phi: Params, o: jax.Array, s: jax.Array, a: jax.Array, alpha_out=None) -> jax.Array:
    """s_{t+1} = gamma([alpha(o_t), beta([s_t, a_t])]). o: float32[B, H, W, C], s: [B, S], a: [B, A]."""
    if alpha_out is None:
        alpha_out = nets.alpha.apply(phi["alpha"], o)
    b = nets.beta.apply(phi["beta"], jnp.concatenate([s, a], -1))
    return nets.gamma.apply(phi["gamma"], jnp.concatenate([alpha_out, b], -1))


def reset_state(nets: Nets, cfg: XSRLConfig, phi: Params, o: jax.Array, key: jax.Array, action_dim: int):
    """spec 3.1: s_0 = phi(o_0, eps, 0) with eps ~ N(0, 0.02^2) (or the paper's s_0 = eps)."""
    eps = cfg.state_noise * jax.random.normal(key, (o.shape[0], cfg.state_dim))
    if cfg.state_init == "noise":
        return eps
    return phi_apply(nets, phi, o, eps, jnp.zeros((o.shape[0], action_dim)))


def next_frame_loss(nets: Nets, phi: Params, omega: Params, o: jax.Array, s: jax.Array, a: jax.Array,
                    o_next: jax.Array, n_stack: int):
    """spec 3.4 Eq. 10: per-image sum of squared errors of sigmoid(omega(s_{t+1})) vs o_{t+1}, batch mean, / n_stack.

    Returns (loss, s_{t+1})."""
    s_next = phi_apply(nets, phi, o, s, a)
    pred = jax.nn.sigmoid(nets.omega.apply(omega, s_next))
    err = jnp.sum((pred - o_next) ** 2, axis=(1, 2, 3))
    return jnp.mean(err) / n_stack, s_next


tanh_gaussian = nw.tanh_gaussian  # spec 3.3


def _per_policy(x: jax.Array, n_policies: int) -> jax.Array:
    """[B, ...] -> [P, B/P, ...]: agents are assigned to policies in contiguous blocks."""
    return x.reshape((n_policies, -1) + x.shape[1:])


def act(nets: Nets, cfg: XSRLConfig, state: XSRLState, s: jax.Array, key: jax.Array, action_dim: int):
    """Actions of every agent from its policy (or uniform for XSRL-random).

    Returns (a: float32[B, A], eps: float32[B, A] the Gaussian noise behind a, for the later reparametrisation)."""
    B = s.shape[0]
    if not cfg.uses_policy:
        a = jax.random.uniform(key, (B, action_dim), minval=-1.0, maxval=1.0)
        return a, jnp.zeros_like(a)
    eps = jax.random.normal(key, (B, action_dim))
    s_p, e_p = _per_policy(s, cfg.n_policies), _per_policy(eps, cfg.n_policies)

    def one(pi, s_i, e_i):
        mu, log_std = nets.policy.apply(pi, s_i)
        return tanh_gaussian(mu, log_std, e_i)[0]

    a = jax.vmap(one)(state.pi, s_p, e_p).reshape(B, action_dim)
    return a, eps


# ------------------------------------------------------------------------------------------------------ updates
def srl_update(nets: Nets, cfg: XSRLConfig, n_stack: int, state: XSRLState, o, s, a, o_next):
    """One Adam step of (phi, omega) on the current B transitions. Returns (state, loss, s_{t+1} before the step)."""
    srl_tx, _, _ = _optimizers(cfg)

    def loss_fn(params):
        phi, omega = params
        return next_frame_loss(nets, phi, omega, o, s, a, o_next, n_stack)

    (loss, s_next), grads = jax.value_and_grad(loss_fn, has_aux=True)((state.phi, state.omega))
    updates, opt = srl_tx.update(grads, state.srl_opt, (state.phi, state.omega))
    phi, omega = optax.apply_updates((state.phi, state.omega), updates)
    return state.replace(phi=phi, omega=omega, srl_opt=opt), loss, s_next


def sample_intrinsic(nets: Nets, cfg: XSRLConfig, state: XSRLState, o, s, s_next, a, eps) -> XSRLState:
    """spec 3.4 sampling: the intrinsic terms of the current transition and their gradients, accumulated.

    o: float32[B, H, W, C] = o_t; s, s_next: [B, S] constants; a: the executed actions [B, A]; eps: their noise.
    """
    P, n = cfg.n_policies, cfg.agents_per_policy
    B = s.shape[0]
    acc = state.acc
    use_inv, use_lpb = cfg.w_inverse > 0, cfg.w_lpb > 0
    a_hat = jnp.zeros_like(a)
    if use_inv:
        x_inv = jnp.concatenate([s, s_next], -1)  # input order (s_t, s_{t+1}) as the code

        def inv_loss(iota):
            a_pred = nets.inverse.apply(iota, x_inv)
            return jnp.sum((a_pred - a) ** 2) / B, a_pred  # sum over agents and action dims / 32

        (loss_inv, a_hat), g_iota = jax.value_and_grad(inv_loss, has_aux=True)(state.iota)
        acc = acc.replace(g_iota=jax.tree.map(jnp.add, acc.g_iota, g_iota), loss_inv=acc.loss_inv + loss_inv)
    a_hat = jax.lax.stop_gradient(a_hat)
    if use_lpb:  # current phi (already updated at this step) with alpha detached, and the frozen phi'
        alpha_now = jax.lax.stop_gradient(nets.alpha.apply(state.phi["alpha"], o))
        s_old = phi_apply(nets, state.phi_old, o, s, a)
    else:
        alpha_now = s_old = jnp.zeros((B, 1))

    def terms(pi, s_i, e_i, a_hat_i, alpha_i, s_old_i):
        mu, log_std = nets.policy.apply(pi, s_i)
        a_th, logp = tanh_gaussian(mu, log_std, e_i)  # a(theta): same value as the executed action
        r_inv = jnp.sum((a_hat_i - a_th) ** 2) / n if use_inv else 0.0
        if use_lpb:
            s_new = phi_apply(nets, state.phi, None, s_i, a_th, alpha_out=alpha_i)
            r_lpb = jnp.sum((s_old_i - s_new) ** 2) / n
        else:
            r_lpb = 0.0
        r_ent = -jnp.mean(logp)
        ext = cfg.w_inverse * r_inv + cfg.w_lpb * r_lpb
        return ext, (r_inv, r_lpb, r_ent)

    def grads(pi, *xs):
        (_, (r_inv, r_lpb, r_ent)), g_ext = jax.value_and_grad(terms, has_aux=True)(pi, *xs)
        if cfg.uses_entropy:
            g_ent = jax.grad(lambda p: terms(p, *xs)[1][2])(pi)
        else:
            g_ent = _zeros_like(pi)
        return g_ext, g_ent, jnp.asarray(r_inv, jnp.float32), jnp.asarray(r_lpb, jnp.float32), r_ent

    split = lambda x: _per_policy(x, P)  # noqa: E731
    g_ext, g_ent, r_inv, r_lpb, r_ent = jax.vmap(grads)(
        state.pi, split(s), split(eps), split(a_hat), split(alpha_now), split(s_old))
    acc = acc.replace(g_ext=jax.tree.map(jnp.add, acc.g_ext, g_ext), g_ent=jax.tree.map(jnp.add, acc.g_ent, g_ent),
                      r_inv=acc.r_inv + r_inv, r_lpb=acc.r_lpb + r_lpb, r_ent=acc.r_ent + r_ent)
    return state.replace(acc=acc)


def policy_update(nets: Nets, cfg: XSRLConfig, state: XSRLState, action_dim: int) -> tuple[XSRLState, dict]:
    """spec 3.4 update, in the code's order: inverse model, temperature, phi' <- phi, policies; zero accumulators."""
    _, ex_tx, temp_tx = _optimizers(cfg)
    acc = state.acc
    iota, iota_opt = state.iota, state.iota_opt
    if cfg.w_inverse > 0:
        upd, iota_opt = ex_tx.update(acc.g_iota, iota_opt, iota)
        iota = optax.apply_updates(iota, upd)
    temp = jnp.exp(state.log_temp)  # the temperature used is the one before its update
    log_temp, temp_opt = state.log_temp, state.temp_opt
    if cfg.auto_entropy:
        target = -float(action_dim)  # H_bar = -A
        g = jnp.exp(log_temp) * (acc.r_ent[0] - cfg.n_pi_samples * target)  # d/dlogT of exp(logT)(r_H1 - n H_bar)
        upd, temp_opt = temp_tx.update(g, temp_opt, log_temp)
        log_temp = optax.apply_updates(log_temp, upd)
        w_ent = temp
    else:
        w_ent = cfg.w_entropy
    # L_pi = -(w_I r_I + w_LPB r_LPB + w_H r_H): its gradient from the accumulated ones
    g_pi = jax.tree.map(lambda e, h: -(e + w_ent * h), acc.g_ext, acc.g_ent)
    upd, pi_opt = jax.vmap(ex_tx.update)(g_pi, state.pi_opt, state.pi)
    pi = optax.apply_updates(state.pi, upd)
    n = cfg.n_pi_samples
    r_i = cfg.w_inverse * acc.r_inv / n + cfg.w_lpb * acc.r_lpb / n  # the reset rule's R_i terms
    logs = {"loss_inverse": acc.loss_inv / n, "r_inverse": acc.r_inv / n, "r_lpb": acc.r_lpb / n,
            "entropy": acc.r_ent / n, "temperature": temp}
    zero_acc = Accum(g_ext=_zeros_like(acc.g_ext), g_ent=_zeros_like(acc.g_ent), g_iota=_zeros_like(acc.g_iota),
                     r_inv=jnp.zeros_like(acc.r_inv), r_lpb=jnp.zeros_like(acc.r_lpb),
                     r_ent=jnp.zeros_like(acc.r_ent), loss_inv=jnp.zeros_like(acc.loss_inv))
    state = state.replace(iota=iota, iota_opt=iota_opt, log_temp=log_temp, temp_opt=temp_opt, phi_old=state.phi,
                          pi=pi, pi_opt=pi_opt, acc=zero_acc, epoch_r=state.epoch_r + r_i,
                          epoch_updates=state.epoch_updates + 1)
    return state, logs


# ----------------------------------------------------------------------------------------------- the reset rule
def epoch_end(nets: Nets, cfg: XSRLConfig, state: XSRLState, key: jax.Array) -> tuple[XSRLState, dict]:
    """The once-per-epoch policy reset (twin policies only) and the epoch's R_i; zeroes the epoch sums."""
    r = state.epoch_r / jnp.maximum(state.epoch_updates, 1)
    logs = {"R_pi": r}
    if cfg.resets_policies:
        _, ex_tx, _ = _optimizers(cfg)
        counters, event, copy_first = reset_decision(state.counters, r[0], r[1], cfg.reset_margin,
                                                     cfg.reset_patience, cfg.keep_first_after)
        fresh = init_policy(nets, cfg, key)
        pi1, pi2 = jax.tree.map(lambda x: x[0], state.pi), jax.tree.map(lambda x: x[1], state.pi)
        o1, o2 = jax.tree.map(lambda x: x[0], state.pi_opt), jax.tree.map(lambda x: x[1], state.pi_opt)
        new1 = _select(event == PI2_BETTER, pi2, pi1)  # pi1 takes pi2's weights (with a new Adam)
        opt1 = _select(event == PI2_BETTER, ex_tx.init(pi2), o1)
        new2 = _select(event == NONE, pi2, _select(copy_first, pi1, fresh))  # only pi2 is ever re-initialised
        opt2 = _select(event == NONE, o2, ex_tx.init(new2))
        stack = lambda a, b: jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)  # noqa: E731
        state = state.replace(pi=stack(new1, new2), pi_opt=stack(opt1, opt2), counters=counters)
        logs.update(reset_event=event, reset_copy_first=copy_first, keep_first=counters.keep_first)
    return state.replace(epoch_r=jnp.zeros_like(state.epoch_r), epoch_updates=jnp.zeros_like(state.epoch_updates)), logs


def _select(pred: jax.Array, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)
