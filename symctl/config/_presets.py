"""The paper's experiments (DESIGN.md's budget table) and the presets beyond it."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from symctl.config._schema import BURGERS_LOG_STD, PPOConfig, SurrogateConfig, TrainConfig

__all__ = ["PAPER_RESULTS", "PRESETS"]


def _burgers(name: str, env: str, method: str, k: int | None, **overrides: Any) -> TrainConfig:
    nu = overrides.pop("nu", None)
    budget: dict[str, Any] = {}
    if k == 5:
        budget = {"ppo_updates_per_collection": 4, "n_collections": 11}
    elif k == 10:
        budget = {"ppo_updates_per_collection": 9, "n_collections": 5}
    if "n_collections" in overrides:  # a budget of its own
        budget["n_collections"] = overrides.pop("n_collections")
    return TrainConfig(
        name=name,
        env=env,
        env_overrides={} if nu is None else {"nu": nu},
        method=method,
        eval_case=env,
        ppo=PPOConfig(log_std_init=BURGERS_LOG_STD, **overrides.pop("ppo", {})),
        surrogate=overrides.pop("surrogate", SurrogateConfig(architecture=env)),
        **budget,
        **overrides,
    )


def _instrumental(architecture: str) -> SurrogateConfig:
    """The surrogate of the ``*-projected`` and ``*-observed`` presets (see PRESETS)."""
    return SurrogateConfig(
        architecture=architecture,
        init="instrumental",
        epochs=0,
        warm_start=False,
        sparsity=0.01,
        consistency=0.0,
        observation_noise=True,
    )


def _ns(
    name: str,
    method: str,
    architecture: str,
    ppo: dict[str, Any] | None = None,
    surrogate: SurrogateConfig | None = None,
) -> TrainConfig:
    return TrainConfig(
        name=name,
        env="ns",
        method=method,
        warmup_steps=1990,
        warmup_low=0.0,
        warmup_high=4.0,
        steps_per_collection=199,
        ppo_updates_per_collection=4,
        n_collections=21,
        baseline_updates=760,
        eval_every=4 if method == "dyna" else 76,
        eval_case="ns",
        ppo=PPOConfig(**{"n_samples": 128, "n_envs": 8, "phase": True, **(ppo or {})}),
        surrogate=surrogate or SurrogateConfig(architecture=architecture),
    )


def _conserved(config: TrainConfig) -> TrainConfig:
    """``config`` with the mean conserved, a linear autoencoder, one PPO epoch (PRESETS)."""
    name = config.name.rsplit("-", 1)[0] + "-conserved"
    surrogate = replace(config.surrogate, activation="identity")
    ppo = replace(config.ppo, n_epochs=1)
    return replace(config, name=name, conserved_mean=True, surrogate=surrogate, ppo=ppo)


def _residual(config: TrainConfig) -> TrainConfig:
    """``config`` with its policy a residual on the P baseline (gain 5; see PRESETS)."""
    name = config.name.rsplit("-", 1)[0] + "-residual"
    return replace(config, name=name, ppo=replace(config.ppo, feedback_gain=5.0))


PRESETS: dict[str, TrainConfig] = {
    cfg.name: cfg
    for cfg in [
        *(
            _burgers(
                f"{env}-{kind}",
                env,
                "model-free" if kind == "baseline" else "dyna",
                None if kind == "baseline" else int(kind[1:]),
            )
            for env in ("burgers-fo", "burgers-po")
            for kind in ("baseline", "k5", "k10")
        ),
        *(
            _burgers(
                f"{env}-nu001-{kind}",
                env,
                "model-free" if kind == "baseline" else "dyna",
                None if kind == "baseline" else 5,
                nu=0.01,
            )
            for env in ("burgers-fo", "burgers-po")
            for kind in ("baseline", "k5")
        ),
        _ns("ns-baseline", "model-free", "ns-lat8"),
        _ns("ns-k5-lat8", "dyna", "ns-lat8"),
        _ns("ns-k5-lat4", "dyna", "ns-lat4"),
        _ns(
            "ns-k5-projected",
            "dyna",
            "ns-lat8",
            # the Burgers observed presets' PPO updates (reports/paper-experiments.md)
            ppo={"projection": 6, "n_samples": 1024, "learning_rate": 1e-4},
            surrogate=replace(_instrumental("ns-lat8"), observation_noise=False),  # no noise
        ),
        _ns("ns-baseline-projected", "model-free", "ns-lat8", ppo={"projection": 6}),
        *(
            _burgers(
                f"{env}-k5-predictive",
                env,
                "dyna",
                5,
                surrogate=SurrogateConfig(
                    architecture=env, init="predictive", sparsity=0.01, consistency=0.0
                ),
            )
            for env in ("burgers-fo", "burgers-po")
        ),
        *(
            _burgers(
                f"{env}-{nu}k5-projected",
                env,
                "dyna",
                5,
                ppo={"projection": 2},
                surrogate=_instrumental(env),
                **({"nu": 0.01} if nu else {}),
            )
            for env in ("burgers-fo", "burgers-po")
            for nu in ("", "nu001-")
        ),
        *(
            _burgers(
                f"{env}-{nu}k5-observed",
                env,
                "dyna",
                5,
                # surrogate samples are cheap: four times the paper's batch per PPO update,
                # at a third of its learning rate (reports/paper-experiments.md)
                ppo={"projection": k, "observer": True, "n_samples": 1024, "learning_rate": 1e-4},
                surrogate=_instrumental(env if k == 2 else f"{env}-lat{k}"),
                warmup_steps=1000,
                n_collections=7,  # 1000 + 7 x 200: the k5 budget of 2400 real steps
                **({"nu": 0.01} if nu else {}),
            )
            for env in ("burgers-fo", "burgers-po")
            for nu, k in (("", 2), ("nu001-", 4))  # nu = 0.01 keeps more than the mean
        ),
        *(
            _burgers(
                f"{env}-{nu}baseline-projected",
                env,
                "model-free",
                None,
                ppo={"projection": 2},
                **({"nu": 0.01} if nu else {}),
            )
            for env in ("burgers-fo", "burgers-po")
            for nu in ("", "nu001-")
        ),
    ]
}
PRESETS.update(
    (f"{env}-{nu}{kind}-residual", _residual(PRESETS[f"{env}-{nu}{kind}-{base}"]))
    for env in ("burgers-fo", "burgers-po")
    for nu in ("", "nu001-")
    for kind, base in (("k5", "observed"), ("baseline", "projected"))
)
PRESETS.update(
    (f"{env}-{nu}k5-conserved", _conserved(PRESETS[f"{env}-{nu}k5-observed"]))
    for env in ("burgers-fo", "burgers-po")
    for nu in ("", "nu001-")
)
"""The paper's experiments (DESIGN.md's budget table), the harder nu = 0.01 cases, and the
``*-k5-predictive`` Burgers presets beyond the paper: the k5 budget with the surrogate
started from the linear least-squares model of the warm-up data (``init="predictive"``),
a sparsity weight of 0.01 and no consistency term, with which the fitted model keeps its
actuators (reports/control-benchmark.md). The ``*-k5-projected`` presets (also at
nu = 0.01) take as the latent model the linear model that instrumental variables estimate
from the data (``init="instrumental"``, ``epochs = 0``: no gradient steps, which on noisy
data pull the conserved mean's coefficient back towards the attenuated least-squares value)
re-estimated on the whole buffer at every refit (``warm_start = false``), give the policy the
projection of the observation onto the two persistent directions of the warm-up
(``[ppo] projection = 2``) and make the surrogate env add the real sensor noise to what the
policy sees (``[surrogate] observation_noise``); the ``*-baseline-projected`` presets are
the model-free baseline with the same policy (and a 200-step random warm-up for its
projection). The ``*-k5-observed`` presets are the projected ones with a Kalman filter
between the sensors and the policy (``[ppo] observer = true``), at the same 2400 real steps
split differently: a random warm-up of 1000 steps (the data that identify the filter's
actuator gain; closed-loop data barely do) and 7 collections of 200, and with PPO updates of
1024 surrogate samples at a learning rate of 1e-4 (the paper's 256 at 3e-4 leave the policy's
gains noisy); at nu = 0.01 the filter, the policy's input and the latent state have 4
dimensions instead of 2. ``ns-k5-projected`` is the Navier--Stokes cavity with the
projected policy (six persistent directions, and the phase ``t / 199`` passed on beside
them) and the instrumental linear latent model, no sensor noise to add, and the observed
presets' PPO updates; ``ns-baseline-projected`` is the model-free NS baseline with the same
policy (and 1990 random-action steps for its projection). Every Navier--Stokes preset, the
paper's included, shows its policy and critic the phase of the episode (``[ppo] phase =
true``: the reward tracks a reference flow that changes with the step, which the paper's
policy of the field alone could not tell apart); ``[ppo] phase = false`` is the paper's
observation (``benchmarks/ablations/ns-k5-projected-no-time.toml``).
The ``*-residual`` presets (Burgers, both nu) are the ``*-k5-observed`` and
``*-baseline-projected`` ones with the policy's action a residual on the P baseline
(``[ppo] feedback_gain = 5``): the actuators receive the proportional controller's command
plus the policy's, so that PPO starts from P and learns a correction of it (residual policy
learning). The ``*-k5-conserved`` presets (Burgers, both nu) are the ``*-k5-observed`` ones
with the observations' mean conserved at zero action by the surrogate, the projection and
the filter (``conserved_mean = true``: the first latent state is the mean and keeps itself,
only the actuators' effect on it is estimated) and linear autoencoders (``[surrogate]
activation = "identity"``: the projection exactly, where the sigmoid units of the
instrumental initialisation bend large coordinates), and with one PPO epoch per update
instead of the paper's 30 (``[ppo] n_epochs = 1``: the critic explains none of the
returns on Burgers, and on PO fewer passes over each batch did better at every step from
30 to 1; reports/paper-experiments.md)."""


#: The paper's reported results per preset: per-step reward (train window; NS: its episode
#: measure), its standard deviation where reported, and the real interactions it counted.
#: Its protocol differs from symctl's (one initial condition for all seeds, NS surrogate
#: steps counted as real, observations one step late), so these are marks, not targets.
PAPER_RESULTS: dict[str, tuple[float, float | None, int]] = {
    "burgers-fo-baseline": (-8.52, 3.47, 12000),
    "burgers-fo-k5": (-17.24, None, 2400),
    "burgers-fo-k10": (-17.22, None, 1200),
    "burgers-po-baseline": (-85.42, None, 12000),
    "burgers-po-k5": (-51.95, None, 2400),
    "burgers-po-k10": (-82.52, None, 1200),
    "ns-baseline": (-24.88, None, 97280),
    "ns-k5-lat8": (-3.61, None, 19456),
    "ns-k5-lat4": (-60.09, None, 19456),
}
