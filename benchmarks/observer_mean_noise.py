"""The Kalman filter's process noise on the conserved mean, measured on trained runs.

Run on the leaderboard's runs (a few minutes on one core)::

    python benchmarks/observer_mean_noise.py [PRESET ...]

Every Burgers run with a filter (``[ppo] observer``) fits its process noise ``Q`` from the
model's residuals with every eigenvalue raised to a floor (``fit_observer``: 0.03 of the mean
measurement variance), the conserved mean's direction too, whose model is exact (its row of
``a`` is 1). A filter without process noise along the mean would average the sensor noise
out as the physics LQG's does (its gain decaying like 1 / t), but would also trust the
model's actuator effect on the mean, which is learned. Per run of each preset (training
seeds 0-2 of ``runs/leaderboard``) the run's latent controllers on the five ``dev`` initial
conditions, behind the run's filter as fitted and behind the same filter with ``Q``'s
component along the mean removed (``(I - m m^T) Q (I - m m^T)``, ``m`` the unit direction a
uniform shift of the field moves the filter's coordinates along). The swap is made after
training: the PPO policy, trained through the fitted filter, is not re-evaluated. Prints a
Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from symctl.evaluation import evaluate
from symctl.pipeline.control import RunPlant, build_controller, run_plant
from symctl.rl.observer import LinearObserver

PRESETS = ("burgers-fo-k5", "burgers-fo-nu001-k5")
SEEDS = (0, 1, 2)
CONTROLLERS = ("lmpc", "lqr")


def mean_direction(observer: LinearObserver) -> np.ndarray:
    """The unit vector along which a uniform shift of the field moves the filter's state."""
    shift = observer.directions @ (np.ones(observer.directions.shape[1]) / observer.scale)
    return np.asarray(shift / np.linalg.norm(shift))


def without_mean_noise(observer: LinearObserver) -> LinearObserver:
    """``observer`` with the component of ``Q`` along the mean's direction removed."""
    m = mean_direction(observer)
    keep = np.eye(len(m)) - np.outer(m, m)
    return dataclasses.replace(observer, q=keep @ observer.q @ keep)


def scores(rp: RunPlant, name: str) -> dict[str, float]:
    """Per-step reward of each window on the dev initial conditions."""
    controller = build_controller(name, rp, 20, None, None)
    result = evaluate(controller, rp.case, seeds="dev", **rp.env_overrides)
    return {w: s.per_step_mean for w, s in result.windows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("presets", nargs="*", default=list(PRESETS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| preset | seed | controller | window | fitted Q | no Q on the mean | difference |")
    print("|---|---|---|---|---:|---:|---:|")
    for preset in args.presets:
        for seed in SEEDS:
            rp = run_plant(f"runs/leaderboard/{preset}/seed-{seed}")
            if rp.observer is None:
                raise SystemExit(f"{preset} has no filter")
            changed = dataclasses.replace(rp, observer=without_mean_noise(rp.observer))
            for name in CONTROLLERS:
                fitted, held = scores(rp, name), scores(changed, name)
                for window in fitted:
                    cells = [f"{fitted[window]:.3f}", f"{held[window]:.3f}"]
                    cells.append(f"{held[window] - fitted[window]:+.3f}")
                    row = [f"`{preset}`", str(seed), name, window, *cells]
                    print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
