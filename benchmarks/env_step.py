"""Wall time per env-step of the batched envs (a benchmark, never a test).

Run: ``.venv/bin/python benchmarks/env_step.py`` (add ``--repeats N``, ``--markdown FILE``).

For every env and batch size B it times ``VectorPDEEnv.step`` (solver, sensors, noise and
reward) on B systems and reports the median over repeats of (time of one batched step) / B.
All figures of one run come from the same process, so their ratios are meaningful even on a
shared machine; absolute numbers move with the load.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from symctl.envs import make_vec_env

CASES = [
    # (label, preset, overrides, batch sizes)
    ("Burgers (auto backend)", "burgers-fo", {}, (1, 16, 64, 256)),
    ("Burgers (numpy FFT)", "burgers-fo", {"backend": "numpy"}, (1, 16, 64, 256)),
    ("Burgers (torch FFT)", "burgers-fo", {"backend": "torch"}, (1, 16, 64, 256)),
    ("Navier-Stokes (direct pressure)", "ns", {}, (1, 16, 64, 256)),
    ("Navier-Stokes (2000 Jacobi sweeps)", "ns", {"pressure": "jacobi"}, (1,)),
]


def time_per_env_step(preset: str, overrides: dict, batch: int, repeats: int) -> float:
    """Median seconds per env-step of ``batch`` systems over ``repeats`` timed steps."""
    steps = {"episode_steps": 10_000} if preset.startswith("burgers") else {}  # NS: 199 at most
    venv = make_vec_env(preset, batch, **steps, **overrides)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = venv.single_action_space.low, venv.single_action_space.high
    actions = rng.uniform(low, high, (repeats + 1, batch, len(low))) * 0.2
    venv.step(actions[0])  # warm-up (first call builds lazy state)
    times = []
    for a in actions[1:]:
        tic = time.perf_counter()
        venv.step(a)
        times.append(time.perf_counter() - tic)
    return statistics.median(times) / batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--markdown", type=Path, help="also write the table to this file")
    args = parser.parse_args()
    lines = [
        f"Per env-step wall time, median of {args.repeats} steps "
        f"({platform.processor() or platform.machine()}, numpy {np.__version__}).",
        "",
        "| env | B = 1 | B = 16 | B = 64 | B = 256 |",
        "|---|---|---|---|---|",
    ]
    for label, preset, overrides, batches in CASES:
        repeats = args.repeats if "jacobi" not in str(overrides) else 3
        cells = {b: time_per_env_step(preset, overrides, b, repeats) for b in batches}
        row = [f"{cells[b] * 1e3:.3f} ms" if b in cells else "—" for b in (1, 16, 64, 256)]
        lines.append(f"| {label} | " + " | ".join(row) + " |")
        print(lines[-1], flush=True)
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
