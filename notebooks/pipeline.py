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
# # The symctl pipeline, step by step through the Python API
#
# `symctl run PRESET --out DIR` does all of this in one command; here every arrow of the
# pipeline is one call: train Dyna-style PPO on the AE+SINDy-C surrogate, export the sparse
# latent model as equations, turn it into a CasADi plant, analyse its equilibria, control
# the real PDE with a latent NMPC beside PPO and the classical baselines, and write the
# report. Open it with `jupytext --to notebook notebooks/pipeline.py`, or run it as a
# script; the test suite runs it with `SYMCTL_FAST=1` (every budget cut).

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import sympy

from symctl.config import PRESETS
from symctl.control import LatentNMPC, analyse
from symctl.controllers import make_baseline
from symctl.evaluation import evaluate, evaluation_task
from symctl.pipeline import export_equations
from symctl.pipeline.control import analyze_run, benchmark_run, run_plant
from symctl.pipeline.report import write_report
from symctl.rl import train
from symctl.runs import save_run
from symctl.symbolic import to_sympy

FAST = os.environ.get("SYMCTL_FAST") == "1"
SEEDS = (42,) if FAST else (42, 123, 789, 2024, 5678)
run_dir = Path(tempfile.mkdtemp()) / "burgers-fo-k5-paper"

# %% [markdown]
# ## 1. Train
#
# `train` runs paper Algorithm 1 on stable-baselines3 and counts every real env-step; the
# full `burgers-fo-k5-paper` budget is 2,400 real steps (about 70 s on 2 cores).

# %%
result = train(PRESETS["burgers-fo-k5-paper"], seed=0, fast=FAST)
save_run(result, run_dir)
print(result.fom_interactions, "real steps;", result.final["windows"]["train"])
assert len(result.buffer) == result.fom_interactions  # every real step is a stored transition

# %% [markdown]
# ## 2. The latent model as equations
#
# The deployed model is the thresholded one; `export_equations` writes `latent_model.json`,
# `equations.tex` and `equations.md`. `threshold_value=...` would refit at another
# threshold.

# %%
equations = export_equations(run_dir)
print(equations.label())
print(equations.render("text"))
expressions = to_sympy(equations.latent)
# the printed equations are the deployed model: its nonzero coefficients, and sympy agrees
assert equations.latent.active_terms == sum(len(sympy.Add.make_args(e)) for e in expressions if e)
expressions  # noqa: B018 (the cell shows the sympy matrix)

# %% [markdown]
# ## 3. The plant, its equilibria and their stability

# %%
plant = run_plant(run_dir).plant
result_analysis = analyse(plant, n_starts=16 if FAST else 64)
for point in result_analysis.equilibria or [result_analysis.fallback]:
    print(point.z, "spectral radius", point.spectral_radius, "ctrb rank", point.ctrb_rank)

# %% [markdown]
# ## 4. A latent NMPC on the real PDE, beside the zero and P controllers
#
# Every controller answers SB3's `predict`, so one evaluation loop scores them all.

# %%
task = evaluation_task("burgers-fo")
nmpc = LatentNMPC(plant, horizon=10 if FAST else 20)
train_scores = {}
for name, controller in [
    ("nmpc", nmpc),
    ("zero", make_baseline("zero", task)),
    ("p", make_baseline("p", task)),
]:
    scores = evaluate(controller, "burgers-fo", SEEDS, task=task).windows
    print(f"{name:5s} train {scores['train'].per_step_mean:9.4g}")
    train_scores[name] = scores["train"].per_step_mean
print("NMPC solves", nmpc.n_solves, "failures", nmpc.n_failures)
assert nmpc.n_solves == len(SEEDS) * task.episode_steps  # one solve per control step

# %% [markdown]
# ## 5. The stages that write files: analysis, benchmark, report

# %%
analyze_run(run_dir, n_starts=16 if FAST else 64)
benchmark = benchmark_run(run_dir, ["ppo", "nmpc", "zero", "p"], SEEDS, 10 if FAST else 20)
report = write_report(run_dir)
print(sorted(p.name for p in report.iterdir()))
# the benchmark stage scores the controllers of section 4 as they scored there
for name, score in train_scores.items():
    windows = benchmark["controllers"][name]["cases"]["nominal"]["windows"]
    assert windows["train"]["per_step_mean"] == score, name

# %%
image = plt.imread(report / "xi.png")
plt.imshow(image)
plt.axis("off")
plt.show()
