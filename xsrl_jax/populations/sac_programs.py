"""SAC populations: Brax's SAC, composed from ``brax.training``'s own pieces, as pure functions that ``jax.vmap``
over a leading member axis (issue 25 item 2).

``brax.training.agents.sac.train`` is one monolithic function (Python loops over evaluations, ``jax.pmap`` over
devices, an ``Evaluator`` object keeping its key): it cannot be vmapped. This module rebuilds its training loop
from the same pieces -- ``sac.losses.make_losses``, the networks of :func:`xsrl_jax.transfer.sac.make_sac_networks`,
``replay_buffers.UniformSamplingQueue``, ``acting.actor_step`` / ``generate_unroll``, ``gradients.
gradient_update_fn``, ``running_statistics`` and ``envs.training.EvalWrapper`` -- with Brax's hyper-parameters,
step arithmetic and key derivation: a member seeded ``s`` draws the keys ``train(seed=s)`` draws on one device, so
a one-member population follows Brax's ``train_sac`` of seed ``s`` (to float32 rounding: pmap on one device and
jit compile to different programs) and member k of a population follows the one-member run of its seed (to the
rounding of vmap's batched matrix products; tests/test_sac_population.py states the bounds).

A member is (seed, representation parameters): the env of every member is the same :class:`ReprEnv`, with the
member's frozen parameters (phi of an XSRL run, an RAE encoder, a random network) traced in, so members whose
representations trace to the same program (same architecture and settings, :func:`program_key`) share one
population: the frozen phi of several XSRL members, or the seeds of one representation. A pixel representation's
convolutions take the members' formulation (``repr.impl`` through :func:`xsrl_jax.nets.members_impl`: on CPU
``auto`` means matmuls, which vmap over per-member kernels as batched products; XLA CPU's grouped convolutions are
slower).

Programs (each ``jit(vmap(...))`` over members, compiled once): ``init`` (training state, env, replay buffer, keys),
``prefill`` (the warm-up transitions), ``epoch`` (the env and gradient steps between two evaluations, one ``lax.scan``)
and ``evaluate`` (deterministic episodes, as Brax's ``Evaluator``). :func:`xsrl_jax.populations.sac.train` runs them as
``brax.training.agents.sac.train`` runs its own and returns each member's parameters and metrics.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from typing import Any, Callable, Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax import envs
from brax.training import acting, gradients, replay_buffers, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from brax.training.agents.sac.train import TrainingState

from xsrl_jax.transfer import sac
from xsrl_jax.config import PROGRAMS_KEPT, SACConfig
from xsrl_jax.transfer.representations import ReprEnv


@flax.struct.dataclass
class MemberState:
    """One member's whole training state (with a leading member axis in a population)."""

    training: TrainingState
    env_state: envs.State
    buffer: Any
    key: jax.Array  # Brax's ``local_key``
    eval_key: jax.Array  # the key Brax's ``Evaluator`` keeps


@dataclasses.dataclass(frozen=True)
class Steps:
    """Brax SAC's step arithmetic (``sac/train.py``) for a config."""

    prefill_actor_steps: int
    env_steps_per_actor_step: int
    evals_after_init: int
    training_steps_per_epoch: int

    @classmethod
    def of(cls, scfg: SACConfig) -> "Steps":
        per = scfg.num_envs  # action_repeat = 1: ReprEnv's decisions are env steps
        prefill = -(-scfg.min_replay_size // scfg.num_envs)
        evals_after_init = max(scfg.num_evals - 1, 1)
        train = -(-(scfg.num_timesteps - prefill * per) // (evals_after_init * per))
        return cls(prefill, per, evals_after_init, train)

    def env_steps_after(self, epoch: int) -> int:
        """Env steps after ``epoch`` training epochs (0: after the prefill)."""
        return (self.prefill_actor_steps + epoch * self.training_steps_per_epoch) * self.env_steps_per_actor_step


def seed_key(seed: int) -> jax.Array:
    """The key ``brax.training.agents.sac.train(seed=seed)`` starts from."""
    return jax.random.PRNGKey(int(seed))


def program_key(renv: ReprEnv) -> str:
    """What fixes a member's program besides its data: the env's config and sizes, and the representation's
    functions as traced (jaxprs: architecture and scalar settings such as XSRL's state noise) on the shapes of its
    frozen parameters. Members with equal keys can share a population."""
    rep = renv.repr
    obs = jax.eval_shape(lambda k: renv.env.reset(k).obs, jax.random.PRNGKey(0))
    frozen = jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)), rep.frozen)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    s = jax.ShapeDtypeStruct((rep.state_dim,), jnp.float32)
    a = jax.ShapeDtypeStruct((renv.action_size,), jnp.float32)
    reset = jax.make_jaxpr(rep.reset)(frozen, obs, key)
    step = jax.make_jaxpr(rep.step)(frozen, obs, s, a, obs, key)
    return "\n".join([repr(renv.env.config), rep.name, str(rep.dim), str(rep.state_dim), str(reset), str(step)])


def member_env(renv: ReprEnv, frozen) -> ReprEnv:
    """``renv`` with the representation parameters ``frozen`` (traced: a member's)."""
    return ReprEnv(renv.env, dataclasses.replace(renv.repr, frozen=frozen))


@dataclasses.dataclass(frozen=True)
class Programs:
    init: Callable  # (seed keys [M, 2], frozen [M, ...]) -> MemberState [M]
    prefill: Callable  # (MemberState, frozen) -> MemberState
    epoch: Callable  # (MemberState, frozen) -> (MemberState, training metrics [M])
    evaluate: Callable  # (MemberState, frozen) -> (MemberState, per-episode eval metrics [M, num_eval_envs])
    final_evaluate: Callable  # (MemberState, frozen, keys [M, 2]) -> per-episode metrics [M, episodes]
    make_policy: Callable
    steps: Steps


_programs: collections.OrderedDict = collections.OrderedDict()


def make_programs(renv: ReprEnv, scfg: SACConfig, final_episodes: int | None = None) -> Programs:
    """The population programs of Brax SAC on ``renv`` (its representation's parameters given per member), built
    once per process for each :func:`program_key`, SAC config and ``final_episodes``: another population of the
    same program (other seeds, other frozen parameters, the next job) reuses their traces and compiled code. The
    last ``PROGRAMS_KEPT`` are kept. ``final_episodes`` None is ``scfg.num_eval_envs`` (one key for both)."""
    final_episodes = int(final_episodes or scfg.num_eval_envs)
    key = (program_key(renv), repr(scfg), final_episodes)
    if key in _programs:
        _programs.move_to_end(key)
        return _programs[key]
    progs = _programs[key] = _build_programs(renv, scfg, final_episodes)
    while len(_programs) > PROGRAMS_KEPT:
        _programs.popitem(last=False)
    return progs


def _build_programs(renv: ReprEnv, scfg: SACConfig, final_episodes: int) -> Programs:
    steps = Steps.of(scfg)
    obs_size, action_size = renv.observation_size, renv.action_size
    episode_length = renv.horizon
    tau = scfg.tau
    normalize_fn = running_statistics.normalize if scfg.normalize_observations else (lambda x, y: x)
    nets = sac.make_sac_networks(obs_size, action_size, normalize_fn, hidden=tuple(scfg.hidden))
    make_policy = sac_networks.make_inference_fn(nets)
    alpha_optimizer = optax.adam(learning_rate=3e-4)
    policy_optimizer = optax.adam(learning_rate=scfg.learning_rate)
    q_optimizer = optax.adam(learning_rate=scfg.learning_rate)
    dummy_obs = jnp.zeros((obs_size,))
    dummy_transition = types.Transition(
        observation=dummy_obs, action=jnp.zeros((action_size,)), reward=0.0, discount=0.0,
        next_observation=dummy_obs, extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}})
    replay_buffer = replay_buffers.UniformSamplingQueue(
        max_replay_size=scfg.max_replay_size, dummy_data_sample=dummy_transition,
        sample_batch_size=scfg.batch_size * scfg.grad_updates_per_step)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        sac_network=nets, reward_scaling=scfg.reward_scaling,
        discounting=scfg.discount(renv.env.config.action_repeat), action_size=action_size)
    alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_optimizer, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, q_optimizer, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, policy_optimizer, pmap_axis_name=None)

    # ---------------------------------------------------------------- Brax sac/train.py, per member, no pmap
    def init_training_state(key) -> TrainingState:
        key_policy, key_q = jax.random.split(key)
        log_alpha = jnp.asarray(0.0, dtype=jnp.float32)
        policy_params = nets.policy_network.init(key_policy)
        q_params = nets.q_network.init(key_q)
        return TrainingState(
            policy_optimizer_state=policy_optimizer.init(policy_params), policy_params=policy_params,
            q_optimizer_state=q_optimizer.init(q_params), q_params=q_params, target_q_params=q_params,
            gradient_steps=types.UInt64(hi=0, lo=0), env_steps=types.UInt64(hi=0, lo=0),
            alpha_optimizer_state=alpha_optimizer.init(log_alpha), alpha_params=log_alpha,
            normalizer_params=running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32"))))

    def sgd_step(carry, transitions):
        ts, key = carry
        key, key_alpha, key_critic, key_actor = jax.random.split(key, 4)
        a_loss, alpha_params, alpha_opt = alpha_update(
            ts.alpha_params, ts.policy_params, ts.normalizer_params, transitions, key_alpha,
            optimizer_state=ts.alpha_optimizer_state)
        alpha = jnp.exp(ts.alpha_params)
        c_loss, q_params, q_opt = critic_update(
            ts.q_params, ts.policy_params, ts.normalizer_params, ts.target_q_params, alpha, transitions,
            key_critic, optimizer_state=ts.q_optimizer_state)
        p_loss, policy_params, policy_opt = actor_update(
            ts.policy_params, ts.normalizer_params, ts.q_params, alpha, transitions, key_actor,
            optimizer_state=ts.policy_optimizer_state)
        target = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, ts.target_q_params, q_params)
        metrics = {"critic_loss": c_loss, "actor_loss": p_loss, "alpha_loss": a_loss, "alpha": jnp.exp(alpha_params)}
        ts = ts.replace(policy_optimizer_state=policy_opt, policy_params=policy_params, q_optimizer_state=q_opt,
                        q_params=q_params, target_q_params=target, gradient_steps=ts.gradient_steps + 1,
                        alpha_optimizer_state=alpha_opt, alpha_params=alpha_params)
        return (ts, key), metrics

    def get_experience(env, ts: TrainingState, env_state, buffer_state, key):
        policy = make_policy((ts.normalizer_params, ts.policy_params))
        env_state, transitions = acting.actor_step(env, env_state, policy, key, extra_fields=("truncation",))
        normalizer_params = running_statistics.update(ts.normalizer_params, transitions.observation)
        buffer_state = replay_buffer.insert(buffer_state, transitions)
        ts = ts.replace(normalizer_params=normalizer_params,
                        env_steps=ts.env_steps + steps.env_steps_per_actor_step)
        return ts, env_state, buffer_state

    def training_step(env, ts, env_state, buffer_state, key):
        experience_key, training_key = jax.random.split(key)
        ts, env_state, buffer_state = get_experience(env, ts, env_state, buffer_state, experience_key)
        buffer_state, transitions = replay_buffer.sample(buffer_state)
        transitions = jax.tree.map(lambda x: jnp.reshape(x, (scfg.grad_updates_per_step, -1) + x.shape[1:]),
                                   transitions)
        (ts, _), metrics = jax.lax.scan(sgd_step, (ts, training_key), transitions)
        metrics["buffer_current_size"] = replay_buffer.size(buffer_state)
        return ts, env_state, buffer_state, metrics

    # ---------------------------------------------------------------- the member programs
    def init(rng, frozen) -> MemberState:
        env = member_env(renv, frozen)
        rng, _ = jax.random.split(rng)  # Brax: the domain randomisation key
        global_key, local_key = jax.random.split(rng)
        local_key = jax.random.fold_in(local_key, 0)  # jax.process_index()
        ts = init_training_state(global_key)
        local_key, rb_key, env_key, eval_key = jax.random.split(local_key, 4)
        env_state = env.reset(jax.random.split(env_key, scfg.num_envs))
        buffer = replay_buffer.init(jax.random.split(rb_key, 1)[0])  # Brax: one key per device
        return MemberState(ts, env_state, buffer, local_key, eval_key)

    def prefill(m: MemberState, frozen) -> MemberState:
        env = member_env(renv, frozen)
        prefill_key, local_key = jax.random.split(m.key)

        def f(carry, _):
            ts, es, bs, key = carry
            key, new_key = jax.random.split(key)
            ts, es, bs = get_experience(env, ts, es, bs, key)
            return (ts, es, bs, new_key), ()

        carry = (m.training, m.env_state, m.buffer, jax.random.split(prefill_key, 1)[0])
        ts, es, bs, _ = jax.lax.scan(f, carry, (), length=steps.prefill_actor_steps)[0]
        return MemberState(ts, es, bs, local_key, m.eval_key)

    def epoch(m: MemberState, frozen):
        env = member_env(renv, frozen)
        epoch_key, local_key = jax.random.split(m.key)

        def f(carry, _):
            ts, es, bs, k = carry
            k, new_key = jax.random.split(k)
            ts, es, bs, metrics = training_step(env, ts, es, bs, k)
            return (ts, es, bs, new_key), metrics

        carry = (m.training, m.env_state, m.buffer, jax.random.split(epoch_key, 1)[0])
        (ts, es, bs, _), metrics = jax.lax.scan(f, carry, (), length=steps.training_steps_per_epoch)
        return MemberState(ts, es, bs, local_key, m.eval_key), jax.tree.map(jnp.mean, metrics)

    def unroll(frozen, params, key, episodes):
        """Brax Evaluator's ``generate_eval_unroll``: the per-episode eval metrics."""
        eval_env = envs.training.EvalWrapper(member_env(renv, frozen))
        first = eval_env.reset(jax.random.split(key, episodes))
        state = acting.generate_unroll(eval_env, first, make_policy(params, deterministic=True), key,
                                       unroll_length=episode_length)[0]
        em = state.info["eval_metrics"]
        return {"episode_metrics": em.episode_metrics, "episode_steps": em.episode_steps}

    def evaluate(m: MemberState, frozen):
        eval_key, unroll_key = jax.random.split(m.eval_key)
        params = (m.training.normalizer_params, m.training.policy_params)
        return m.replace(eval_key=eval_key), unroll(frozen, params, unroll_key, scfg.num_eval_envs)

    def final_evaluate(m: MemberState, frozen, key):  # sac.evaluate_policy: an Evaluator keyed ``key``
        params = (m.training.normalizer_params, m.training.policy_params)
        return unroll(frozen, params, jax.random.split(key)[1], final_episodes)

    donate = functools.partial(jax.jit, donate_argnums=(0,))
    return Programs(init=jax.jit(jax.vmap(init)), prefill=donate(jax.vmap(prefill)), epoch=donate(jax.vmap(epoch)),
                    evaluate=jax.jit(jax.vmap(evaluate)), final_evaluate=jax.jit(jax.vmap(final_evaluate)),
                    make_policy=make_policy, steps=steps)


# ------------------------------------------------------------------------------------------------ host side
def eval_summary(per_episode: dict, training_metrics: dict | None = None) -> dict:
    """Brax ``Evaluator.run_evaluation``'s aggregated metrics from one member's per-episode metrics."""
    em = jax.tree.map(np.asarray, per_episode)
    metrics = {}
    for fn, suffix in ((np.mean, ""), (np.std, "_std")):
        for name, value in em["episode_metrics"].items():
            lengths = np.maximum(em["episode_steps"], 1.0).astype(float)
            metrics[f"eval/episode_{name}{suffix}"] = fn(value / lengths if name.endswith("per_step") else value)
    metrics["eval/avg_episode_length"] = np.mean(em["episode_steps"])
    metrics["eval/std_episode_length"] = np.std(em["episode_steps"])
    return {**(training_metrics or {}), **metrics}


def stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *trees)


def member(tree: Any, k: int) -> Any:
    return jax.tree.map(lambda x: x[k], tree)
