"""The config classes and the checks that run when one is built.

:class:`TrainConfig` with its :class:`PPOConfig` and :class:`SurrogateConfig` tables.
"""

from __future__ import annotations

import inspect
import math
import numbers
from dataclasses import dataclass, field, fields, replace
from typing import Any

from symctl.errors import ConfigError, UnknownNameError, suggest

__all__ = ["BURGERS_LOG_STD", "METHODS", "PPOConfig", "SurrogateConfig", "TrainConfig"]

METHODS = ("dyna", "model-free")
OBSERVER_MODELS = ("linear", "surrogate")  # [ppo] observer_model
BURGERS_LOG_STD = math.log(0.1)  # std 1 of the physical actions in [-10, 10]


@dataclass(frozen=True)
class PPOConfig:
    """Stable-baselines3 PPO settings (the paper's by default).

    Attributes
    ----------
    learning_rate, gamma, gae_lambda, max_grad_norm, clip_range, n_epochs, batch_size
        SB3's PPO arguments of the same names.
    n_samples : int
        Transitions per update (RLlib's train batch: 256 for Burgers, 128 for NS), split
        over ``n_envs`` parallel envs.
    n_envs : int
        Parallel envs of an update.
    hidden : int
        One hidden layer of ``hidden`` tanh units for the actor and one for the critic (the
        paper's parameter counts exactly).
    log_std_init : float
        Initial log standard deviation of the Gaussian policy on the rescaled actions
        ``[-1, 1]``; the Burgers presets take ``log(0.1)``, a standard deviation of 1 in
        physical units as in the paper, not 10 (the ±10 bound).
    projection : int
        ``k > 0``: actor and critic see the projection of the observation onto ``k``
        persistent directions of the warm-up data
        (:class:`~symctl.rl.policy.PersistentProjection`; a model-free run collects
        ``warmup_steps`` random-action steps for it, counted); 0, the paper's choice, the
        raw observation.
    observer : bool
        Dyna runs with ``projection = k``: actor and critic see the Kalman-filter estimate
        of the projection under a linear model fitted to the buffer
        (:mod:`symctl.rl.observer`). Needs ``[surrogate] observation_noise`` (its
        measurement noise is the real sensors').
    observer_floor : float
        The least process noise of the filter's model, as a fraction of the measurement
        noise variance (at least 1e-3).
    observer_model : {"linear", "surrogate"}
        The filter's model: ``"linear"``, a linear model of the projection identified
        beside the surrogate (:class:`~symctl.rl.observer.LinearObserver`); or
        ``"surrogate"``, the surrogate itself, behind an extended Kalman filter on its latent
        state (:class:`~symctl.rl.latent_filter.LatentEKF`: one model for PPO's env, the
        filter and the MPCs; nonlinear where the library is). ``"surrogate"`` needs linear
        (identity) autoencoders and filters the surrogate's latent state, so ``projection``
        is not used for it (0).
    feedback_gain : float
        ``k > 0`` (Burgers): the policy's action is a residual on the proportional
        controller of gain ``k``, the actuators receive ``clip(-k mean(sensors) + r)``
        (:class:`~symctl.rl.wrappers.Residual`) in the surrogate env, the real collections
        and the evaluation alike; 0, the paper's choice, the policy's action itself.
    phase : bool
        Navier--Stokes: the phase ``t / T`` of the episode is appended to what actor and
        critic see (``T`` the task's :attr:`~symctl.envs.PDETask.phase_steps`, 199 on the
        cavity, whose reward tracks the reference flow of step ``t``). PPO's env reads
        ``t`` from the env, the real collections, the evaluation and a saved run count it
        from ``episode_start`` (:class:`~symctl.rl.wrappers.PhaseController`); the buffer
        and the surrogate keep the observation alone. On in every Navier--Stokes preset;
        off is the paper's observation (and what a saved config without the key reads
        as); an error on Burgers, which is time-invariant.
    """

    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    max_grad_norm: float = 0.5
    clip_range: float = 0.3
    n_epochs: int = 30
    batch_size: int = 128
    n_samples: int = 256
    n_envs: int = 16
    hidden: int = 128
    log_std_init: float = 0.0
    projection: int = 0
    observer: bool = False
    observer_floor: float = 0.03
    observer_model: str = "linear"
    feedback_gain: float = 0.0
    phase: bool = False

    def __post_init__(self) -> None:
        _check_types(self, "ppo")
        _check_range(self, "ppo", "learning_rate", "max_grad_norm", "clip_range", above=0.0)
        _check_range(self, "ppo", "gamma", above=0.0, most=1.0)
        _check_range(self, "ppo", "gae_lambda", least=0.0, most=1.0)
        _check_range(self, "ppo", "n_epochs", "n_envs", "hidden", least=1)
        _check_range(self, "ppo", "projection", least=0)
        _check_range(self, "ppo", "observer_floor", "feedback_gain", least=0.0)
        # SB3 normalises advantages over a minibatch: it needs two samples (an assert there)
        _check_range(self, "ppo", "batch_size", "n_samples", least=2)
        if self.n_samples % self.n_envs:
            raise ConfigError(
                f"[ppo] n_samples ({self.n_samples}) must be a multiple of n_envs ({self.n_envs})"
            )
        if self.observer_model not in OBSERVER_MODELS:
            raise UnknownNameError("[ppo] observer_model", self.observer_model, OBSERVER_MODELS)
        if self.observer_model == "surrogate" and (not self.observer or self.projection):
            raise ConfigError(
                '[ppo] observer_model = "surrogate" filters the surrogate\'s latent state: it '
                "needs observer = true and projection = 0"
            )
        if self.observer and self.observer_model == "linear" and not self.projection:
            raise ConfigError(
                "[ppo] observer = true filters the projection: it needs projection = k >= 1"
            )

    @property
    def n_steps(self) -> int:
        """Steps per env per update (SB3's ``n_steps``)."""
        return self.n_samples // self.n_envs


@dataclass(frozen=True)
class SurrogateConfig:
    """AE+SINDy-C settings: architecture preset, loss weights, fit and thresholding.

    Attributes
    ----------
    architecture : str
        A key of :data:`~symctl.surrogate.model.ARCHITECTURES` (latent sizes, widths).
    activation : str
        The autoencoders' hidden units (the paper's code: sigmoid).
    reconstruction, sparsity, consistency, multistep : float
        The loss weights (:class:`~symctl.surrogate.losses.LossWeights`); ``sparsity`` is
        also the output-error fit's L1 weight on Ξ.
    horizon : int
        Steps of the multi-step term, and the output-error fit's window length.
    lr, batch_size : float, int
        Adam's learning rate; the gradient fit's minibatch.
    epochs : int
        Epochs of the gradient fit, or full-batch iterations of the output-error fit, per
        fit; 0 (with a data-driven ``init``) keeps the initialisation as the model.
    threshold, threshold_rounds : float, int
        Sequential thresholding of ``|Ξ|`` (:mod:`symctl.surrogate.threshold`).
    threshold_every_refit : bool
        Threshold at every refit of the Dyna loop (mask frozen) and run PPO's last
        updates on the last sparse model; off, the paper's order: once after the last
        update.
    buffer_capacity : int
        Most on-policy transitions the buffer keeps (first in, first out; the warm-up is
        never dropped).
    init : str
        ``"random"``, ``"predictive"`` or ``"instrumental"``
        (:mod:`symctl.surrogate.init`).
    observation_noise : bool
        The surrogate env adds the real task's sensor noise to what PPO sees
        (:class:`~symctl.surrogate.env.SurrogateTask`); off, the paper's noise-free decoded
        prediction.
    warm_start : bool
        Refits start from the last model; off, from the initialisation on the whole
        buffer.
    fit : str
        ``"gradient"``, the paper's loss on noisy one-step pairs, or ``"output-error"``
        (:mod:`symctl.surrogate.output_error`: windows of ``horizon`` transitions, every
        window's initial latent state fitted with the model).
    refit_epochs : int
        Iterations of a warm-started output-error refit (0: ``epochs``).
    fresh_last_refit : bool
        The Dyna loop's refit after its last collection starts from the initialisation
        (``epochs`` iterations), so that the deployed model is one fit of the whole buffer,
        not the end of a chain of short refits (docs/surrogate.md).
    state_degree : int
        The largest degree of the library's state terms (0: the architecture's, 3 for
        every preset's).
    energy_preserving : bool
        The library's quadratic state terms keep the latent energy (advection's structure:
        ``Architecture(energy_preserving=True)``); needs ``state_degree = 2``.
    """

    architecture: str = "burgers-fo"
    activation: str = "sigmoid"
    reconstruction: float = 1.0
    sparsity: float = 1.0
    consistency: float = 1.0
    multistep: float = 0.0
    horizon: int = 5
    lr: float = 1e-3
    batch_size: int = 64
    epochs: int = 100
    threshold: float = 0.15
    threshold_rounds: int = 3
    threshold_every_refit: bool = False
    buffer_capacity: int = 2400
    init: str = "random"
    observation_noise: bool = False
    warm_start: bool = True
    fit: str = "gradient"
    refit_epochs: int = 0
    fresh_last_refit: bool = False
    state_degree: int = 0
    energy_preserving: bool = False

    def __post_init__(self) -> None:
        from symctl.surrogate.autoencoder import ACTIVATIONS
        from symctl.surrogate.fit import FIT_METHODS
        from symctl.surrogate.init import INITIALISATIONS
        from symctl.surrogate.model import ARCHITECTURES

        _check_types(self, "surrogate")
        if self.init not in INITIALISATIONS:
            raise UnknownNameError("surrogate initialisation", self.init, INITIALISATIONS)
        if self.fit not in FIT_METHODS:
            raise UnknownNameError("surrogate fit", self.fit, FIT_METHODS)
        if self.fit == "output-error" and self.epochs == 0:
            raise ConfigError(
                '[surrogate] fit = "output-error" needs epochs >= 1 (its full-batch iterations)'
            )
        if self.fit == "gradient" and self.refit_epochs:
            raise ConfigError(
                '[surrogate] refit_epochs is the output-error fit\'s (fit = "output-error"); the '
                "gradient fit runs epochs per refit"
            )

        if self.architecture not in ARCHITECTURES:
            raise UnknownNameError("surrogate architecture", self.architecture, ARCHITECTURES)
        if self.activation not in ACTIVATIONS:
            raise UnknownNameError("surrogate activation", self.activation, ACTIVATIONS)
        weights = ("reconstruction", "sparsity", "consistency", "multistep", "threshold")
        _check_range(self, "surrogate", *weights, least=0.0)
        _check_range(self, "surrogate", "lr", above=0.0)
        _check_range(self, "surrogate", "batch_size", "horizon", "threshold_rounds", least=1)
        _check_range(self, "surrogate", "epochs", least=0)
        if self.epochs == 0 and self.init == "random":
            raise ConfigError(
                "[surrogate] epochs = 0 keeps the initialisation as the model: it needs a "
                "data-driven init (predictive or instrumental), not random"
            )
        if self.epochs == 0 and self.warm_start:
            raise ConfigError(
                "[surrogate] epochs = 0 with warm_start = true never changes the model after "
                "the first fit: set warm_start = false so that refits re-estimate it"
            )
        if self.threshold_every_refit and not self.warm_start:
            raise ConfigError(
                "[surrogate] threshold_every_refit needs warm_start = true (a refit from the "
                "initialisation would bring back the terms the threshold removed)"
            )
        if self.energy_preserving and self.state_degree != 2:
            raise ConfigError(
                "[surrogate] energy_preserving = true constrains quadratic state terms: it "
                f"needs state_degree = 2, got {self.state_degree}"
            )
        if self.fresh_last_refit and not self.warm_start:
            raise ConfigError(
                "[surrogate] fresh_last_refit = true needs warm_start = true (without warm "
                "starts every refit is a fresh fit already)"
            )
        _check_range(
            self,
            "surrogate",
            "buffer_capacity",
            "refit_epochs",
            "state_degree",
            least=0,
        )


@dataclass(frozen=True)
class TrainConfig:
    """One training run: the env, the method, the budget, PPO and the surrogate.

    Attributes
    ----------
    env : str
        Env preset (``burgers-fo``, ``burgers-po``, ``ns``); ``env_overrides`` adjust it
        (``nu = 0.01`` for the hard cases). Training episodes are the preset's (Burgers:
        20 steps, NS: 199).
    method : {"dyna", "model-free"}
    warmup_steps : int
        Random-action real steps before the first fit (Dyna), actions drawn uniformly from
        ``[warmup_low, warmup_high]`` per actuator in physical units (Burgers: U[-1, 1], the
        paper's; NS: U[0, 4]).
    steps_per_collection : int
        Real steps collected with the current policy after each round of surrogate training.
    ppo_updates_per_collection : int
        PPO updates on the surrogate per collection (``k_dyn - 1``).
    n_collections : int
        Collections (Dyna), each followed by a refit.
    baseline_updates : int
        PPO updates on the real env (model-free).
    eval_every : int
        Evaluate the policy on the real env every this many collections (Dyna) or updates
        (model-free), and at the end.
    eval_case : str
        Evaluation case of :mod:`symctl.evaluation` for the curve and the final table, run
        with the same ``env_overrides`` (so the nu = 0.01 presets are evaluated at nu = 0.01);
        Burgers runs are also scored on the out-of-distribution bell case at the end.
    conserved_mean : bool
        Whether the models take the observations' mean as conserved at zero action (Burgers:
        its periodic domain conserves the field's mean, which only the forcing moves; exact
        for the grid mean, approximate for the mean of sensors that sample the field). The
        surrogate's first latent state is then the mean, kept exactly by its latent model
        (``Architecture(conserved_mean=True)``; it needs ``[surrogate] init =
        "instrumental"`` and ``epochs = 0`` or ``fit = "output-error"``), and so are the first
        direction of the policy's projection and the first state of its filter (``[ppo]
        projection``, ``observer``).
        Off, the paper's choice, every direction and coefficient is estimated, and from noisy
        data the mean's persistence comes out below 1 (reports/ablations/surrogate-fidelity.md).
    """

    name: str = "custom"
    env: str = "burgers-fo"
    env_overrides: dict[str, Any] = field(default_factory=dict)
    method: str = "dyna"
    warmup_steps: int = 200
    warmup_low: float = -1.0
    warmup_high: float = 1.0
    steps_per_collection: int = 200
    ppo_updates_per_collection: int = 4
    n_collections: int = 11
    baseline_updates: int = 60
    eval_every: int = 1
    eval_case: str = "burgers-fo"
    conserved_mean: bool = False
    ppo: PPOConfig = field(default_factory=PPOConfig)
    surrogate: SurrogateConfig = field(default_factory=SurrogateConfig)

    def __post_init__(self) -> None:
        from symctl.envs import ENV_PRESETS, BurgersTask
        from symctl.evaluation import CASES

        _check_types(self, "")
        if self.method not in METHODS:
            raise UnknownNameError("training method", self.method, METHODS)
        if self.env not in ENV_PRESETS:
            raise UnknownNameError("env preset", self.env, ENV_PRESETS)
        if self.eval_case not in CASES:
            raise UnknownNameError("evaluation case", self.eval_case, CASES)
        counts = ("steps_per_collection", "n_collections", "baseline_updates", "eval_every")
        _check_range(self, "", *counts, least=1)
        _check_range(self, "", "ppo_updates_per_collection", "warmup_steps", least=0)
        if self.warmup_low > self.warmup_high:
            raise ConfigError(
                f"warmup_low ({self.warmup_low}) must not exceed warmup_high ({self.warmup_high})"
            )
        episode_steps = _check_env_overrides(self.env, self.env_overrides)
        eval_env = CASES[self.eval_case].preset  # built with the same overrides
        sensors = [
            {**_task_defaults(e), **self.env_overrides}.get("n_sensors")
            for e in (self.env, eval_env)
        ]
        if ENV_PRESETS[self.env][0] != ENV_PRESETS[eval_env][0] or sensors[0] != sensors[1]:
            raise ConfigError(
                f"eval_case {self.eval_case!r} runs another system than env {self.env!r}; "
                "the policy could not act on it"
            )
        if self.ppo.feedback_gain and ENV_PRESETS[self.env][0] is not BurgersTask:
            raise ConfigError(
                f"[ppo] feedback_gain is the gain of the proportional controller of Burgers' "
                f"sensors and actuators; env {self.env!r} has none (set it to 0)"
            )
        if self.ppo.phase and ENV_PRESETS[self.env][0] is BurgersTask:
            raise ConfigError(
                f"[ppo] phase = true shows the policy the phase of a time-varying reward; env "
                f"{self.env!r} (Burgers) is time-invariant: set it to false"
            )
        if self.conserved_mean:
            self._check_conserved_mean()
        if self.ppo.observer and self.method != "dyna":
            raise ConfigError(
                "[ppo] observer = true is for Dyna runs (its model is refitted with the buffer)"
            )
        if self.ppo.observer and not self.surrogate.observation_noise:
            raise ConfigError(
                "[ppo] observer = true filters the real sensor noise: it needs [surrogate] "
                "observation_noise = true, so that PPO trains on observations as noisy"
            )
        if self.ppo.observer_model == "surrogate" and self.surrogate.activation != "identity":
            raise ConfigError(
                '[ppo] observer_model = "surrogate" decodes the latent state with a linear map: '
                f'it needs [surrogate] activation = "identity", got {self.surrogate.activation!r}'
            )
        whole_episodes = ["warmup_steps"] if self.method == "dyna" or self.ppo.projection else []
        if self.method == "dyna":
            whole_episodes.append("steps_per_collection")
        for name in whole_episodes:  # the warm-up and the collections are whole episodes
            steps = getattr(self, name)
            if steps < 1 or steps % episode_steps:
                raise ConfigError(
                    f"{name} ({steps}) must be a positive multiple of the episode length "
                    f"({episode_steps} steps): the warm-up and the Dyna collections are whole "
                    "episodes"
                )

    def _check_conserved_mean(self) -> None:
        from symctl.envs import ENV_PRESETS, BurgersTask

        if ENV_PRESETS[self.env][0] is not BurgersTask:
            raise ConfigError(
                f"conserved_mean = true takes the observations' mean as conserved at zero "
                f"action, as on Burgers' periodic domain; env {self.env!r} does not conserve it"
            )
        s = self.surrogate
        if self.method == "dyna" and (
            s.init != "instrumental" or (s.epochs and s.fit == "gradient")
        ):
            raise ConfigError(
                "conserved_mean = true sets the surrogate's mean coordinate in the instrumental "
                "initialisation and keeps it without gradient steps or in the output-error fit: "
                f'it needs [surrogate] init = "instrumental" and epochs = 0 or fit = '
                f'"output-error" (got {s.init!r}, {s.epochs} and {s.fit!r})'
            )
        from symctl.surrogate.autoencoder import ZERO_AT_ZERO

        if s.fit == "output-error" and s.activation not in ZERO_AT_ZERO:
            raise ConfigError(
                'conserved_mean = true with [surrogate] fit = "output-error" keeps the zero '
                f"field at latent zero through units whose act(0) = 0 ({', '.join(ZERO_AT_ZERO)}), "
                f"not {s.activation!r}"
            )
        if self.method == "model-free" and not self.ppo.projection:
            raise ConfigError(
                "conserved_mean = true shapes the surrogate and the policy's projection; a "
                "model-free run without [ppo] projection has neither"
            )

    @property
    def real_step_budget(self) -> int:
        """Real env steps used for training (docs/design.md, "Dyna-style PPO")."""
        if self.method == "model-free":
            warmup = self.warmup_steps if self.ppo.projection else 0  # for the projection
            return warmup + self.baseline_updates * self.ppo.n_samples
        return self.warmup_steps + self.n_collections * self.steps_per_collection

    def fast(self) -> TrainConfig:
        """The same code path with every budget cut (tests, quick looks; never a report)."""
        return replace(
            self,
            env_overrides={**self.env_overrides, "episode_steps": 10},
            warmup_steps=20 if self.method == "dyna" else min(self.warmup_steps, 20),
            steps_per_collection=10,
            ppo_updates_per_collection=min(self.ppo_updates_per_collection, 1),
            n_collections=min(self.n_collections, 2),
            baseline_updates=min(self.baseline_updates, 2),
            eval_every=1,
            ppo=replace(self.ppo, n_samples=32, n_envs=4, batch_size=16, n_epochs=2),
            surrogate=replace(
                self.surrogate,
                epochs=min(self.surrogate.epochs, 2),
                refit_epochs=min(self.surrogate.refit_epochs, 1),
                threshold_rounds=1,
                horizon=min(self.surrogate.horizon, 5),  # the fast episodes have 10 steps
            ),
        )


def _at(section: str) -> str:
    return f"[{section}] " if section else ""


_KINDS = {
    "float": "a finite number",
    "int": "an integer",
    "bool": "true or false",
    "str": "a string",
}


def _checked(value: Any, kind: str) -> Any:
    """``value`` as a value of the annotation ``kind``, or None when it is not one.

    Integers are accepted (and converted) where a float is expected, never the other way;
    booleans are neither numbers nor integers here (TOML and JSON keep them apart).
    """
    if isinstance(value, bool):
        return value if kind == "bool" else None
    if kind == "float" and isinstance(value, numbers.Real) and math.isfinite(value):
        return float(value)
    if kind == "int" and isinstance(value, numbers.Integral):
        return int(value)
    if kind == "str" and isinstance(value, str):
        return value
    return None


def _check_types(config: Any, section: str) -> None:
    """Check every field of a frozen config dataclass against its annotation.

    Raises
    ------
    ConfigError
        Naming the table and the field: ``[ppo] learning_rate must be a finite number, got
        'fast'``.
    """
    for f in fields(config):
        value, kind = getattr(config, f.name), str(f.type)
        if kind in _KINDS:
            checked = _checked(value, kind)
            if checked is None:
                raise ConfigError(f"{_at(section)}{f.name} must be {_KINDS[kind]}, got {value!r}")
            object.__setattr__(config, f.name, checked)  # 1 -> 1.0 where a float is expected
        elif kind.startswith("dict"):
            if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
                raise ConfigError(f"{_at(section)}{f.name} must be a table, got {value!r}")
        elif kind in ("PPOConfig", "SurrogateConfig") and type(value).__name__ != kind:
            raise ConfigError(f"{_at(section)}{f.name} must be a table, got {value!r}")


def _check_range(
    config: Any,
    section: str,
    *names: str,
    least: float | None = None,
    above: float | None = None,
    most: float | None = None,
) -> None:
    """Check that fields lie in ``[least, most]`` (or ``(above, most]``)."""
    for name in names:
        value = getattr(config, name)
        if least is not None and not value >= least:
            raise ConfigError(f"{_at(section)}{name} must be >= {least}, got {value!r}")
        if above is not None and not value > above:
            raise ConfigError(f"{_at(section)}{name} must be > {above}, got {value!r}")
        if most is not None and not value <= most:
            raise ConfigError(f"{_at(section)}{name} must be <= {most}, got {value!r}")


def _task_defaults(env: str) -> dict[str, Any]:
    """The keyword arguments an env preset builds its task with (defaults included)."""
    from symctl.envs import ENV_PRESETS

    cls, kwargs = ENV_PRESETS[env]
    defaults = {
        name: p.default
        for name, p in inspect.signature(cls).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    return {**defaults, **kwargs}


def _check_env_overrides(env: str, overrides: dict[str, Any]) -> int:
    """Check the names and types of ``env_overrides``; return the episode length.

    A value must have the type of the task argument's default (a number for ``nu``, an
    integer for ``episode_steps``, a string for ``initial_condition``); its range is the
    task's to check when it is built.
    """
    defaults = _task_defaults(env)
    for key, value in overrides.items():
        if key == "controlgym_compat":
            raise ConfigError(
                "[env_overrides] controlgym_compat is not a training setting (the evaluation "
                "sets the semantics by its protocol)"
            )
        if key not in defaults:
            raise ConfigError(
                f"unknown key {key!r} in [env_overrides] of env {env!r}{suggest(key, defaults)}; "
                f"known: {', '.join(defaults)}"
            )
        kind = type(defaults[key]).__name__
        if kind in _KINDS and _checked(value, kind) is None:
            raise ConfigError(f"[env_overrides] {key} must be {_KINDS[kind]}, got {value!r}")
    steps = overrides.get("episode_steps", defaults["episode_steps"])
    if steps < 1:
        raise ConfigError(f"[env_overrides] episode_steps must be >= 1, got {steps}")
    return int(steps)
