"""Configs with one source of defaults: the dataclasses (XSRL, RAE, SAC), registered as Hydra config nodes
(:func:`register`). The YAML files of ``conf/`` and ``conf_transfer/`` hold only what an env, a preset or a run
changes; :func:`from_dict` turns a config group back into its dataclass, refusing unknown keys with the valid ones."""

from __future__ import annotations

import dataclasses

ALGOS = ("xsrl", "xsrl_maxent", "xsrl_random")
# the convolution formulations of xsrl_jax.nets (``impl``); "auto" picks among the first two per layer
IMPLS = ("lax", "fast", "matmul")
# configs whose compiled programs a process keeps, per kind (solo XSRL, RAE, populations; compiled code of a
# few MB each on the CPU)
PROGRAMS_KEPT = 4
IMAGE_PIXELS = 3 * 64 * 64  # spec 5: RAE pp = prod([3, 64, 64]) / state_dim (not multiplied by n_stack)


@dataclasses.dataclass(frozen=True)
class XSRLConfig:
    """Hyper-parameters (defaults: the original code, spec 3 and 0); ``algo`` picks the ablation."""

    algo: str = "xsrl"
    state_dim: int = 20  # README of the original: --state_dim 20 for every env (paper: 30 for the cheetah)
    alpha_dim: int = 30
    num_envs: int = 32
    n_policies: int = 2  # resetPi: agents 0..B/2-1 follow pi1, the rest pi2
    w_inverse: float = 0.5
    w_lpb: float = 1.0
    w_entropy: float = 0.0  # fixed entropy weight (MaxEnt: 1); ignored with auto_entropy
    auto_entropy: bool = True
    temp_init: float = 0.1
    lr: float = 1e-4  # phi, omega
    lr_explor: float = 1e-4  # inverse model, policies
    lr_temp: float = 1e-4
    pi_batch_size: int = 128
    min_pi_update: int = 512
    epoch_steps: int = 2048
    state_noise: float = 0.02  # s_0 = phi(o_0, eps, 0), eps ~ N(0, 0.02^2)
    state_init: str = "phi"  # 'phi' (code) or 'noise' (paper: s_0 ~ N(0, 0.02^2))
    beta_hidden: tuple[int, ...] = (128, 256, 32)  # code; the paper's Table 3 says (128, 512, 32)
    reset_margin: float = 0.05
    reset_patience: int = 2
    keep_first_after: int = 5
    max_resample: int = 500  # envs with a bump test: colliding actions are re-drawn up to this many times (spec 3.1)
    visit_cell: float = 0.1  # envs with an exploration map: its cell size (m), one map per epoch
    init: str = "torch"
    impl: str = "auto"

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; valid algos: {list(ALGOS)}")
        if self.state_init not in ("phi", "noise"):
            raise ValueError(f"unknown state_init {self.state_init!r}; valid: ['phi', 'noise']")
        if self.num_envs % self.n_policies:
            raise ValueError(f"num_envs ({self.num_envs}) must be a multiple of n_policies ({self.n_policies})")
        if self.pi_batch_size % self.agents_per_policy:
            raise ValueError(f"pi_batch_size ({self.pi_batch_size}) must be a multiple of the agents per policy "
                             f"({self.agents_per_policy})")
        if self.epoch_steps % self.pi_update:
            raise ValueError(f"epoch_steps ({self.epoch_steps}) must be a multiple of the policy update interval "
                             f"({self.pi_update})")

    # spec 3.5, assert_args_XSRL
    @property
    def agents_per_policy(self) -> int:
        return self.num_envs // self.n_policies

    @property
    def n_pi_samples(self) -> int:
        return self.pi_batch_size // self.agents_per_policy

    @property
    def pi_update(self) -> int:
        return max(self.n_pi_samples, self.min_pi_update)

    @property
    def pi_sampling(self) -> int:
        return self.pi_update // self.n_pi_samples

    @property
    def uses_policy(self) -> bool:
        return self.algo != "xsrl_random"

    @property
    def uses_entropy(self) -> bool:
        return self.auto_entropy or self.w_entropy > 0

    @property
    def resets_policies(self) -> bool:
        return self.n_policies == 2 and self.uses_policy


# what the ablations change (spec 0, 4; the original README's flags)
PRESETS = {
    "xsrl": {},  # --autoEntropyTuning True --weightLPB 1 --weightInverse 0.5 --resetPi True
    "xsrl_maxent": dict(n_policies=1, w_inverse=0.0, w_lpb=0.0, w_entropy=1.0, auto_entropy=False),  # entropy only
    "xsrl_random": dict(n_policies=1, w_inverse=0.0, w_lpb=0.0, w_entropy=0.0, auto_entropy=False),  # uniform actions
}


def algo_preset(algo: str, **overrides) -> XSRLConfig:
    """The original's three runs (spec 0, 4): full XSRL, XSRL-MaxEnt, XSRL-random."""
    if algo not in PRESETS:
        raise ValueError(f"unknown algo {algo!r}; valid algos: {list(PRESETS)}")
    return XSRLConfig(algo=algo, **{**PRESETS[algo], **overrides})


@dataclasses.dataclass(frozen=True)
class RAEConfig:
    """The RAE baseline (spec 5)."""

    state_dim: int = 20
    num_envs: int = 32
    lr: float = 1e-4  # encoder and decoder
    latent_lambda: float = 1e-6  # decoder_latent_lambda
    weight_decay: float = 1e-7  # decoder only, Adam's coupled L2 (PyTorch Adam weight_decay)
    epoch_steps: int = 2048
    explor: bool = False
    explor_policy: str | None = None  # RAE-explor: a transfer run directory (repr=ground_truth) of this env
    explor_prob: float = 0.5
    init: str = "torch"
    impl: str = "auto"

    def __post_init__(self):
        if self.state_dim < 1 or self.num_envs < 1 or self.epoch_steps < 1:
            raise ValueError("state_dim, num_envs and epoch_steps must be >= 1")
        if not 0.0 <= self.explor_prob <= 1.0:
            raise ValueError(f"explor_prob must lie in [0, 1], got {self.explor_prob}")

    @property
    def latent_weight(self) -> float:
        return IMAGE_PIXELS / self.state_dim * self.latent_lambda


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Brax SAC settings; defaults: the original's where Brax allows them (spec 6.2)."""

    num_timesteps: int = 3_000_000  # env steps (decisions) in all
    num_envs: int = 125  # 125 envs and 16 gradient steps per actor step = the original's 64 per 2 x 250 steps
    grad_updates_per_step: int = 16
    batch_size: int = 256
    learning_rate: float = 5e-4  # actor and critic (Brax: temperature fixed at 3e-4)
    discounting: float | None = None  # None: 0.99 ** action_repeat (0.96059601 pendulum/cheetah, 0.99 maze)
    tau: float = 0.02
    max_replay_size: int = 100_000
    min_replay_size: int = 50_000  # warm-up transitions before any update
    hidden: tuple[int, ...] = (128, 512, 128)
    normalize_observations: bool = True  # running mean/std, clipped to +-200 before and +-10 after (spec 6.2)
    num_evals: int = 100
    num_eval_envs: int = 10  # deterministic episodes per learning-curve point (spec 6.6)
    reward_scaling: float = 1.0

    def __post_init__(self):
        if self.min_replay_size >= self.num_timesteps:
            raise ValueError(f"min_replay_size ({self.min_replay_size}) must be < num_timesteps "
                             f"({self.num_timesteps}): no update would happen")
        if self.num_evals < 1:
            raise ValueError("num_evals must be >= 1 (with 2 or more, the first one is before training)")

    def discount(self, action_repeat: int) -> float:
        return float(self.discounting) if self.discounting is not None else 0.99 ** action_repeat


def from_dict(cls, options: dict, group: str, fixed: dict | None = None, tuples: tuple[str, ...] = ()):
    """``cls(**fixed, **options)`` from a config group; unknown keys are refused with the valid ones. ``tuples``:
    fields given as lists in YAML/JSON."""
    fixed = dict(fixed or {})
    fields = {f.name for f in dataclasses.fields(cls)} - set(fixed)
    unknown = sorted(set(options) - fields)
    if unknown:
        raise ValueError(f"unknown {group} option(s) {unknown}; valid options: {sorted(fields)}")
    options = {k: tuple(v) if k in tuples else v for k, v in options.items()}
    return cls(**fixed, **options)


def defaults(cls, drop: tuple[str, ...] = (), **changes) -> dict:
    """The default fields of dataclass ``cls`` as a plain config node (tuples as lists), ``drop`` left out."""
    node = {f.name: getattr(cls, f.name) for f in dataclasses.fields(cls) if f.name not in drop}
    node.update(changes)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in node.items()}


def register() -> None:
    """The dataclass defaults as Hydra config nodes: group ``algo`` (``xsrl``, ``xsrl_maxent``, ``xsrl_random``:
    XSRLConfig with each preset's changes), ``rae_defaults`` (RAEConfig) and ``sac_defaults`` (SACConfig), which
    ``conf_transfer/rae.yaml`` and ``conf_transfer/config.yaml`` extend. ``num_envs`` is a run's top-level key;
    ``max_resample`` and ``visit_cell`` keep their defaults (no CLI key, as before)."""
    from hydra.core.config_store import ConfigStore  # Hydra only for the CLIs: the algorithm imports this module

    cs = ConfigStore.instance()
    for name, changes in PRESETS.items():
        node = defaults(XSRLConfig, ("algo", "num_envs", "max_resample", "visit_cell"), **changes)
        cs.store(group="algo", name=name, node={"name": name, **node})
    cs.store(name="rae_defaults", node=defaults(RAEConfig, ("num_envs",)))
    cs.store(name="sac_defaults", node=defaults(SACConfig))
