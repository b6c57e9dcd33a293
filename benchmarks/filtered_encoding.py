r"""The filtered controllers' encoder: the surrogate's, or the decoder's inverse (dev seeds).

Run on demand on finished Dyna run directories of the ν = 0.01 Burgers presets whose policy
acts through a filter (about a minute per run on one core)::

    python benchmarks/filtered_encoding.py runs/leaderboard/burgers-fo-nu001-k5/seed-0 ...

A run's latent LQR and NMPC act on the filter's reconstruction of the observation
(:class:`~symctl.rl.observer.FilteredController`), which the plant encodes with the
surrogate's encoder: a regression of the latent state on *one noisy* observation, so it
shrinks what it is given (printed: the map ``E D`` from a latent state through the decoder
and back). Here the same controllers with the plant's encoder replaced by the decoder's
least-squares inverse (:meth:`~symctl.control.LatentPlant.with_decoder_inverse`), exact for
a noise-free field (and, behind the surrogate's own filter, ``[ppo] observer_model =
"surrogate"``, the filter's latent estimate itself: there :func:`run_plant` now builds the
plant with this inverse, and the ``encoder`` rows rebuild it with the trained encoder, which
the pipeline used before). Printed: the
per-step reward of each window on the five ``dev`` initial conditions of the run's case and
of the bell case of its sensors, for both encoders.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from typing import Any

import numpy as np
import torch

from symctl.control import LatentPlant
from symctl.evaluation import evaluate, evaluation_task
from symctl.evaluation.protocol import CASES
from symctl.pipeline.control import RunPlant, build_controller, run_plant

HORIZON = 20  # the pipeline's NMPC horizon


def decoder_maps(rp: RunPlant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linear decoder ``H``, its offset and ``E D`` of the run's surrogate (float64)."""
    model = copy.deepcopy(rp.surrogate).double()
    k = model.architecture.n_latent_state
    with torch.no_grad():
        origin = model.decode(torch.zeros(1, k, dtype=torch.float64))
        decoded = model.decode(torch.eye(k, dtype=torch.float64))
        h = (decoded - origin).numpy().T
        round_trip = (model.encode(decoded) - model.encode(origin)).numpy().T
    return h, origin[0].numpy(), round_trip


def with_encoder(rp: RunPlant) -> RunPlant:
    """The run's plant with the surrogate's trained encoder.

    :func:`run_plant` builds it so for a run behind a linear observer.
    """
    task = evaluation_task(rp.case, **rp.env_overrides)
    plant = LatentPlant.from_surrogate(rp.surrogate, task, rp.plant.latent)
    return dataclasses.replace(rp, plant=plant)


def cases_of(rp: RunPlant) -> tuple[str, str]:
    """The ν = 0.01 case of the run's sensors and their bell case."""
    sensors = "fo" if rp.info.config.env == "burgers-fo" else "po"
    if rp.env_overrides.get("nu") != 0.01:
        raise SystemExit(f"{rp.info.directory}: a nu = 0.01 Burgers run is needed")
    return f"burgers-{sensors}-nu001", f"burgers-{sensors}-bell"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    args = parser.parse_args(argv)
    for directory in args.runs:
        rp = run_plant(directory)
        if rp.observer is None:
            raise SystemExit(f"{directory}: its policy acts through no filter")
        print(f"{directory}: E D = {np.round(decoder_maps(rp)[2], 3).tolist()}", flush=True)
        inverse = dataclasses.replace(rp, plant=rp.plant.with_decoder_inverse())
        plants: dict[str, Any] = {"encoder": with_encoder(rp), "decoder inverse": inverse}
        for case in cases_of(rp):
            task = evaluation_task(case)
            for name in ("lqr", "nmpc"):
                for label, plant in plants.items():
                    controller = build_controller(name, plant, HORIZON, None, task)
                    rewards = evaluate(controller, case, seeds="dev", task=task).rewards
                    windows = CASES[case].windows.items()
                    cells = ", ".join(f"{w} {rewards[:, a:b].mean():.2f}" for w, (a, b) in windows)
                    print(f"  {case} {name} {label:15s} {cells}", flush=True)


if __name__ == "__main__":
    main()
