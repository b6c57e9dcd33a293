# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # The two PDE environments and the classical baselines
#
# Burgers 1D (ControlGym's physics) and the Navier–Stokes lid-driven cavity (PDEControlGym's),
# run under the classical baselines that every learned controller is compared with. Open it
# with `jupytext --to notebook notebooks/environments.py`, or run it as a script; the test
# suite runs it with `SYMCTL_FAST=1` (fewer steps).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from symctl.controllers import make_baseline
from symctl.envs import make_env
from symctl.evaluation import evaluate, evaluation_task

FAST = os.environ.get("SYMCTL_FAST") == "1"
STEPS = 10 if FAST else 100

# %% [markdown]
# ## Burgers: zero control against the proportional controller
#
# With ν = 1 the state smooths out within one control step and only the conserved spatial
# mean costs anything; the P controller `u_i = -5 mean(sensors in actuator i)` removes it.


# %%
def space_time(controller_name: str, steps: int = STEPS) -> np.ndarray:
    env = make_env("burgers-fo", episode_steps=steps)
    controller = make_baseline(controller_name, env.task)
    obs, info = env.reset(seed=42)
    states = [info["state"]]
    for _ in range(steps):
        action, _ = controller.predict(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        states.append(info["state"])
    return np.array(states)


fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
fields = {name: space_time(name) for name in ("zero", "p")}
# zero control keeps the spatial mean, to rounding; the P controller moves it towards 0
np.testing.assert_allclose(fields["zero"].mean(axis=1), fields["zero"][0].mean(), atol=1e-12)
assert abs(fields["p"][-1].mean()) < abs(fields["zero"][-1].mean())
for ax, (name, field) in zip(axes, fields.items(), strict=True):
    image = ax.imshow(
        field,
        aspect="auto",
        origin="lower",
        cmap="RdBu_r",
        extent=(0, 1, 0, 0.05 * (len(field) - 1)),
        vmin=-1,
        vmax=1,
    )
    ax.set(title=f"Burgers FO, {name} control", xlabel="x")
axes[0].set_ylabel("t [s]")
fig.colorbar(image, ax=axes)

# %% [markdown]
# ## The evaluation protocol
#
# Five seeds, each with its own initial condition, per-step rewards in the `train` (steps
# 0–19) and `extrapolation` (20–99) windows.

# %%
seeds = (42, 123) if FAST else (42, 123, 789, 2024, 5678)
scores = {}
for name in ("zero", "p"):
    task = evaluation_task("burgers-fo")
    result = evaluate(make_baseline(name, task), "burgers-fo", seeds, task=task)
    print(name, {w: round(s.per_step_mean, 3) for w, s in result.windows.items()})
    scores[name] = result.windows
assert all(scores["p"][w].per_step_mean > scores["zero"][w].per_step_mean for w in scores["p"])

# %% [markdown]
# ## Navier–Stokes: the lid-driven cavity under the open-loop schedule `3 - 5 t`

# %%
env = make_env("ns")
controller = make_baseline("open-loop", env.task)
obs, info = env.reset(seed=0)
state = None
for _ in range(20 if FAST else 199):
    action, state = controller.predict(obs, state)
    obs, reward, terminated, truncated, info = env.step(action)
assert info["t"] == (20 if FAST else 199)  # the env counts its own steps
u, v = info["state"][..., 0], info["state"][..., 1]
grid = env.task.solver.grid
fig, ax = plt.subplots(figsize=(4.5, 4))
ax.streamplot(grid, grid, u, v, density=1.2, color=np.hypot(u, v), cmap="viridis")
ax.set(
    title=f"velocity at step {info['t']}, reward {reward:.3f}",
    xlabel="x",
    ylabel="y",
    aspect="equal",
)
