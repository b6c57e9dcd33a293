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
# # Sparsity of Ξ across presets and seeds
#
# How sparse are the latent SINDy-C models that Dyna-style training learns, which latent
# variables and controls do their dynamics use, and is the discovered structure the same
# from one training seed to the next? Point `SYMCTL_RUNS` at a directory of Dyna run
# directories (for example a sweep's output, `DIR/<preset>/seed-<s>/`); without it the
# notebook trains the runs it needs (in the test suite's fast mode, `SYMCTL_FAST=1`, two
# presets times two seeds with every budget cut).

# %%
import itertools
import os
from pathlib import Path
from tempfile import mkdtemp

import matplotlib.pyplot as plt
import numpy as np

from symctl.config import PRESETS
from symctl.rl import make_surrogate, train
from symctl.runs import load_buffer, load_surrogate, read_run, save_run
from symctl.symbolic import LatentModel
from symctl.symbolic.plots import plot_coefficients
from symctl.symbolic.sweep import threshold_sweep

FAST = os.environ.get("SYMCTL_FAST") == "1"
PRESET_NAMES = ("burgers-fo-k5-paper", "burgers-po-k5-paper")
TRAIN_SEEDS = (0, 1) if FAST else (0, 1, 2)
THRESHOLDS = (0.0, 1e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.15, 0.3)

if os.environ.get("SYMCTL_RUNS"):
    root = Path(os.environ["SYMCTL_RUNS"])
    directories = sorted(p.parent for p in root.glob("**/surrogate-dense/surrogate.json"))
else:
    root = Path(mkdtemp())
    directories = []
    for preset, seed in itertools.product(PRESET_NAMES, TRAIN_SEEDS):
        directory = root / preset / f"seed-{seed}"
        save_run(train(PRESETS[preset], seed=seed, fast=FAST), directory)
        directories.append(directory)
runs = {d: read_run(d) for d in directories}
print(len(runs), "runs")

# %% [markdown]
# ## The dense models and their deployed (thresholded) versions
#
# `surrogate-dense/` is the model before the final thresholding, `surrogate/` the deployed
# one. The heatmaps show the deployed Ξ of the first seed of each preset.

# %%
dense = {d: LatentModel.from_model(load_surrogate(d, dense=True)) for d in runs}
deployed = {d: LatentModel.from_model(load_surrogate(d)) for d in runs}
for d, info in runs.items():
    print(
        f"{info.config.name:22s} seed {info.seed}: {deployed[d].active_terms:3d} of "
        f"{deployed[d].coefficients.size} terms deployed; largest dense |Ξ| "
        f"{np.abs(dense[d].coefficients).max():.3g}"
    )
    # the count is the one training recorded when it thresholded the dense model
    assert deployed[d].active_terms == info.metrics["threshold"]["active_terms"][-1]
for preset in PRESET_NAMES:
    first = next(d for d, info in runs.items() if info.config.name == preset)
    plot_coefficients(deployed[first], title=f"{preset}, seed {runs[first].seed}")
plt.show()

# %% [markdown]
# ## Active terms against the threshold
#
# Terms of the dense model hidden below each threshold (no refit), with the held-out
# one-step error: the curve from which to pick a threshold.

# %%
fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5), layout="constrained")
for d, info in runs.items():
    surrogate = make_surrogate(info.config, info.seed).warm_start(
        load_surrogate(d, dense=True), n_fits=info.metrics["threshold"]["dense_fits"]
    )
    points = threshold_sweep(surrogate, load_buffer(d), THRESHOLDS)
    # hiding without a refit keeps exactly the dense coefficients at least the threshold
    hidden = [int((np.abs(dense[d].coefficients) >= p["threshold"]).sum()) for p in points]
    assert [p["active_terms"] for p in points] == hidden
    label = f"{info.config.name} s{info.seed}"
    left.plot(
        [p["threshold"] for p in points], [p["active_terms"] for p in points], "o-", label=label
    )
    right.plot([p["threshold"] for p in points], [p["one_step_error"] for p in points], "o-")
for ax, name in ((left, "active terms"), (right, "held-out one-step error")):
    ax.set_xscale("symlog", linthresh=1e-4)
    ax.set_xlabel("threshold")
    ax.set_ylabel(name)
left.legend(fontsize=7)
plt.show()

# %% [markdown]
# ## Which latent variables and controls do the dynamics use?
#
# For every latent variable, the sum of |Ξ| over the terms it appears in (dense models).


# %%
def usage(model: LatentModel) -> np.ndarray:
    """Sum of |Ξ| over the terms containing each variable (``z_x`` then ``z_u``)."""
    weight = np.abs(model.coefficients).sum(axis=1)  # per term, over the equations
    return (model.exponents > 0).T.astype(float) @ weight


first = dense[directories[0]]  # the presets here share the 2 + 2 latent sizes
names = [f"z_x{i + 1}" for i in range(first.n_state)]
names += [f"z_u{j + 1}" for j in range(first.n_control)]
table = np.array([usage(dense[d]) for d in runs])
fig, ax = plt.subplots(figsize=(6, 0.5 + 0.4 * len(runs)), layout="constrained")
image = ax.imshow(table, aspect="auto", cmap="viridis")
ax.set_xticks(range(len(names)), names)
ax.set_yticks(range(len(runs)), [f"{i.config.name} s{i.seed}" for i in runs.values()])
fig.colorbar(image, ax=ax, label="Σ|Ξ| of its terms")
plt.show()

# %% [markdown]
# ## Is the structure consistent across seeds?
#
# Latent coordinates are only defined up to permutation and sign, so the comparison is of
# the *support*: the set of active (equation, term) pairs at a threshold, matched over the
# permutations of the latent states, by Jaccard overlap between pairs of seeds of a preset.


# %%
def support(model: LatentModel, threshold: float) -> np.ndarray:
    """Boolean (terms, equations) mask of coefficients at least ``threshold``."""
    return np.abs(model.coefficients) >= threshold


def overlap(a: LatentModel, b: LatentModel, threshold: float) -> float:
    """Best Jaccard overlap of the supports over permutations of the latent states."""
    best = 0.0
    n = a.n_state
    rows = {tuple(row): i for i, row in enumerate(b.exponents)}
    for sigma in itertools.permutations(range(n)):
        # a's state i is b's state sigma[i]: a term with exponents e is b's term e' with
        # e'[sigma[i]] = e[i], and a's equation i is b's equation sigma[i]
        index = []
        for row in a.exponents:
            mapped = row.copy()
            mapped[list(sigma)] = row[:n]
            index.append(rows[tuple(mapped)])
        mb = support(b, threshold)[index][:, list(sigma)]
        ma = support(a, threshold)
        union = (ma | mb).sum()
        best = max(best, 1.0 if union == 0 else (ma & mb).sum() / union)
    return best


for preset in PRESET_NAMES:
    members = [d for d, info in runs.items() if info.config.name == preset]
    for threshold in (1e-3, 0.01, 0.15):
        values = [
            overlap(dense[a], dense[b], threshold) for a, b in itertools.combinations(members, 2)
        ]
        print(f"{preset:16s} threshold {threshold:<6g} Jaccard overlap {np.mean(values):.2f}")
        assert all(0 <= v <= 1 for v in values)
        assert all(overlap(dense[a], dense[a], threshold) == 1 for a in members)
