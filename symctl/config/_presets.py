"""The training presets: the paper's, the default Dyna method, linear identification."""

from __future__ import annotations

import sys
from dataclasses import replace
from typing import Any

from symctl.config._schema import BURGERS_LOG_STD, PPOConfig, SurrogateConfig, TrainConfig
from symctl.errors import ConfigError

__all__ = [
    "ABLATION_STEPS",
    "PAPER_RESULTS",
    "PRESETS",
    "RENAMED",
    "preset_order",
    "preset_summary",
    "resolve_preset",
]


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


def _linear_id(env: str, nu: bool) -> TrainConfig:
    """The Burgers linear-identification preset of ``env`` (at nu = 0.01 with ``nu``; PRESETS)."""
    k = 4 if nu else 2  # nu = 0.01 keeps more than the mean
    return _burgers(
        f"{env}-{'nu001-' if nu else ''}k5-linear-id",
        env,
        "dyna",
        5,
        # surrogate samples are cheap: four times the paper's batch per PPO update, at a
        # third of its learning rate, one epoch (reports/ablations/paper-experiments.md)
        ppo={
            "projection": k,
            "observer": True,
            "n_samples": 1024,
            "learning_rate": 1e-4,
            "n_epochs": 1,
        },
        surrogate=replace(_instrumental(env if k == 2 else f"{env}-lat{k}"), activation="identity"),
        warmup_steps=1000,
        # actions uniform in [-3, 3] per actuator, not [-1, 1]: data that excite the modes
        # the model must identify through the sensor noise (reports/ablations/warmup-box.md)
        warmup_low=-3.0,
        warmup_high=3.0,
        n_collections=7,  # 1000 + 7 x 200: the k5 budget of 2400 real steps
        conserved_mean=True,
        **({"nu": 0.01} if nu else {}),
    )


def _output_error(config: TrainConfig, name: str) -> TrainConfig:
    """``config`` with its surrogate fitted by output error, thresholded at every refit.

    The default Dyna presets (see PRESETS): linear autoencoders (the cavity's linear-id
    preset has sigmoid ones) and the SINDy-C model learned jointly by
    :func:`~symctl.surrogate.fit_output_error` from its instrumental starting point, the
    library linear (the quadratic one predicts no better on held-out data and its refits
    blow up on the policy's data: reports/model-quality.md), warm-started refits of 100
    iterations inside the loop and a fresh fit of the whole buffer after the last collection
    (a chain of short warm-started refits lets the autoencoders drift: docs/surrogate.md),
    thresholded at 0.01 at every refit with the mask frozen, and PPO's last updates on that
    sparse model.
    """
    surrogate = replace(
        config.surrogate,
        fit="output-error",
        activation="identity",
        state_degree=1,
        epochs=1500,
        refit_epochs=100,
        warm_start=True,
        fresh_last_refit=True,
        horizon=20,
        sparsity=0.0,
        threshold=0.01,
        threshold_every_refit=True,
    )
    return replace(config, name=name, surrogate=surrogate)


PRESETS: dict[str, TrainConfig] = {
    cfg.name: cfg
    for cfg in [
        *(
            _burgers(
                f"{env}-{kind}" if kind == "baseline" else f"{env}-{kind}-paper",
                env,
                "model-free" if kind == "baseline" else "dyna",
                None if kind == "baseline" else int(kind[1:]),
            )
            for env in ("burgers-fo", "burgers-po")
            for kind in ("baseline", "k5", "k10")
        ),
        *(
            _burgers(
                f"{env}-nu001-baseline" if kind == "baseline" else f"{env}-nu001-k5-paper",
                env,
                "model-free" if kind == "baseline" else "dyna",
                None if kind == "baseline" else 5,
                nu=0.01,
            )
            for env in ("burgers-fo", "burgers-po")
            for kind in ("baseline", "k5")
        ),
        _ns("ns-baseline", "model-free", "ns-lat8"),
        _ns("ns-k5-lat8-paper", "dyna", "ns-lat8"),
        _ns("ns-k5-lat4-paper", "dyna", "ns-lat4"),
        _ns(
            "ns-k5-linear-id",
            "dyna",
            "ns-lat8",
            # the Burgers observed presets' PPO updates (reports/ablations/paper-experiments.md)
            ppo={"projection": 6, "n_samples": 1024, "learning_rate": 1e-4},
            surrogate=replace(_instrumental("ns-lat8"), observation_noise=False),  # no noise
        ),
        *(_linear_id(env, nu) for env in ("burgers-fo", "burgers-po") for nu in (False, True)),
    ]
}
PRESETS.update(
    (name, _output_error(PRESETS[f"{name}-linear-id"], name))
    for name in [f"{env}-{nu}k5" for env in ("burgers-fo", "burgers-po") for nu in ("", "nu001-")]
    + ["ns-k5"]
)
"""The training presets, per case (Burgers FO and PO at nu = 1 and nu = 0.01; the cavity).

- ``{case}-k5`` and ``ns-k5``, the default Dyna method: autoencoders and SINDy-C learned
  jointly by output error (:func:`_output_error`), thresholded at every refit (on ``test``
  better than linear identification at nu = 0.01 and on the cavity; at nu = 1 FO not
  separated in the train window, worse in extrapolation: reports/output-error-dyna.md).
- ``{case}-k5-paper``, ``burgers-{fo,po}-k10-paper``, ``ns-k5-lat8-paper`` and
  ``ns-k5-lat4-paper``, the paper's configurations: nonlinear autoencoders, the gradient fit
  of its loss, one threshold after the last update.
- ``{case}-k5-linear-id`` and ``ns-k5-linear-id``, linear identification: the linear rows of
  SINDy-C by instrumental variables, no gradient step, behind a fixed projection as the
  autoencoder (on the cavity behind the instrumental start's sigmoid autoencoder).
- ``{case}-baseline`` and ``ns-baseline``, model-free PPO at the paper's budget.

``{case}`` is ``burgers-fo``, ``burgers-po``, ``burgers-fo-nu001`` or ``burgers-po-nu001``.
Old names of presets resolve through :data:`RENAMED`.

The linear-identification presets came out of a chain of ablation steps (a fit from the
least-squares model, the policy on a projection, a Kalman filter in front of it, a
residual on P; reports/ablations/): each step is a TOML file on top of one of these
presets in ``benchmarks/ablations/steps/``, under its old preset name, which
:func:`resolve_preset` points to. The Burgers linear-identification presets
(:func:`_linear_id`) take as the latent model the linear model that instrumental variables
estimate (``init="instrumental"``, ``epochs = 0``) re-estimated on the whole buffer at every
refit, behind a linear projection onto the warm-up's persistent directions with the mean
conserved at zero action (``conserved_mean = true``); the policy sees a Kalman filter's
estimate (``[ppo] observer = true``) of that projection (2 directions, 4 at nu = 0.01), and
the 2400 real steps are a random warm-up of 1000 and 7 collections of 200, with PPO updates
of 1024 surrogate samples at a learning rate of 1e-4 and one epoch. ``ns-k5-linear-id``
shows its policy six persistent directions.

Every Navier--Stokes preset, the paper's included, shows its policy and critic the phase
``t / 199`` of the episode (``[ppo] phase = true``: the reward tracks a reference flow that
changes with the step); ``[ppo] phase = false`` is the paper's observation
(``benchmarks/ablations/ns-k5-projected-no-time.toml``)."""


#: The paper's reported results per preset: per-step reward (train window; NS: its episode
#: measure), its standard deviation where reported, and the real interactions it counted.
#: Its protocol differs from symctl's (one initial condition for all seeds, NS surrogate
#: steps counted as real, observations one step late), so these are marks, not targets.
PAPER_RESULTS: dict[str, tuple[float, float | None, int]] = {
    "burgers-fo-baseline": (-8.52, 3.47, 12000),
    "burgers-fo-k5-paper": (-17.24, None, 2400),
    "burgers-fo-k10-paper": (-17.22, None, 1200),
    "burgers-po-baseline": (-85.42, None, 12000),
    "burgers-po-k5-paper": (-51.95, None, 2400),
    "burgers-po-k10-paper": (-82.52, None, 1200),
    "ns-baseline": (-24.88, None, 97280),
    "ns-k5-lat8-paper": (-3.61, None, 19456),
    "ns-k5-lat4-paper": (-60.09, None, 19456),
}


#: Names of presets before the learned model had its own (old name: new name). The paper's
#: ``burgers-fo-k5`` and its kin are now ``...-paper``; the names without the suffix are the
#: output-error presets, so only the names that were not reused resolve.
RENAMED: dict[str, str] = {
    **{
        f"{env}-{nu}k5-conserved": f"{env}-{nu}k5-linear-id"
        for env in ("burgers-fo", "burgers-po")
        for nu in ("", "nu001-")
    },
    "ns-k5-projected": "ns-k5-linear-id",
    "burgers-fo-k10": "burgers-fo-k10-paper",
    "burgers-po-k10": "burgers-po-k10-paper",
    "ns-k5-lat8": "ns-k5-lat8-paper",
    "ns-k5-lat4": "ns-k5-lat4-paper",
}


#: Presets that became TOML files of ``benchmarks/ablations/steps/`` (the steps that led to
#: the linear-identification presets), by their old names.
ABLATION_STEPS: frozenset[str] = frozenset(
    [
        *(f"{env}-k5-predictive" for env in ("burgers-fo", "burgers-po")),
        *(
            f"{env}-{nu}{kind}"
            for env in ("burgers-fo", "burgers-po")
            for nu in ("", "nu001-")
            for kind in (
                "k5-projected",
                "k5-observed",
                "k5-residual",
                "baseline-projected",
                "baseline-residual",
            )
        ),
        "ns-baseline-projected",
    ]
)


def resolve_preset(name: str) -> str:
    """``name``, or the preset it was renamed to (with a one-line notice on stderr).

    Raises
    ------
    ConfigError
        If ``name`` is an ablation step, which is a TOML file now (the message names it).
    """
    if name in ABLATION_STEPS:
        raise ConfigError(
            f"{name!r} is no longer a preset: it is the ablation step "
            f"benchmarks/ablations/steps/{name}.toml of the repository; pass that file"
        )
    if name in RENAMED:
        new = RENAMED[name]
        print(f"symctl: preset {name!r} is now called {new!r}", file=sys.stderr)
        return new
    return name


#: What each family of presets runs, by the end of its name (the longest match wins).
_FAMILIES = {
    "-k5": "default Dyna method: autoencoders and SINDy-C fitted jointly by output error",
    "-paper": "the paper's configuration (nonlinear autoencoders, gradient fit)",
    "-linear-id": "linear identification: instrumental variables, no gradient step",
    "-baseline": "model-free PPO",
}


def _family(name: str) -> str | None:
    return max((s for s in _FAMILIES if name.endswith(s)), key=len, default=None)


def preset_summary(name: str) -> str:
    """One line on what preset ``name`` runs: its family, case and real-step budget."""
    config = PRESETS[name]
    family = _family(name)
    what = _FAMILIES[family] if family else "preset"
    nu = config.env_overrides.get("nu")
    case = config.env + ("" if nu is None else f" (nu = {nu:g})")
    return f"{what}; {case}, {config.real_step_budget:,} real steps"


def preset_order() -> list[str]:
    """The presets' names: the default Dyna presets, the paper's, linear id, baselines, the rest."""
    order = list(_FAMILIES)
    return sorted(PRESETS, key=lambda n: (order.index(_family(n) or "-k5"), n))
