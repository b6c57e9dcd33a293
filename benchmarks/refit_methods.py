"""Ways to make the paper's gradient refit faster, measured side by side (a benchmark, not a test).

Run: ``.venv/bin/python benchmarks/refit_methods.py [--epochs 100]`` (about five minutes on
one core; it sets ``TORCHINDUCTOR_CACHE_DIR`` to a new temporary directory, so the first
compilation is a cold one).

The fit is the paper's (its loss, Adam at lr 1e-3, gradient norm clipped at 1, 100 epochs of
minibatch 64) on 2,600 noise-free Burgers FO transitions (``surrogate.burgers_buffer``), on
one thread. Every row starts from the same initial weights and reports its wall time, the
per-step time, and the held-out one-step error on the validation episodes, so a faster row
only counts if it learns as well:

- ``Surrogate.fit``: the library's fit (it also scores the validation loss every epoch and
  keeps the best epoch's weights; its per-step figure is the wall time over the steps).
- ``eager``: this file's minimal loop around the same loss (shuffle, step; no per-epoch
  validation), the reference for the rows below.
- ``torch.compile``: the same loop with the loss compiled by Inductor (forward and
  backward), once with a cold compilation cache and once with a warm one; the compilation
  is inside the wall time, as a user of one refit would pay it.
- ``torch.func``: a functional step, the gradient from ``torch.func.grad_and_value`` over
  the parameters as a dict (``functional_call``), then the same fused Adam.
- ``Surrogate.fit``, minibatch 512: the library's fit with eight times the minibatch
  (``batch_size``), the learning rate scaled by the square root of the ratio.
- ``L-BFGS``: full batch, strong Wolfe line search, 300 iterations (second order, no
  minibatches).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch
from surrogate import burgers_buffer

from symctl.surrogate import Surrogate
from symctl.surrogate.fit import normalised_error, stable_split
from symctl.surrogate.losses import LossWeights, loss_terms
from symctl.surrogate.model import AESINDyC

Loss = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
Gradients = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], None]


class Problem:
    """The buffer's train and validation transitions and the model's initial weights."""

    def __init__(self) -> None:
        buffer = burgers_buffer(noise=0.0)
        reference = Surrogate("burgers-fo", seed=0, num_threads=1)
        self.buffer, self.architecture = buffer, reference.architecture
        train, val = stable_split(buffer, reference.val_fraction, reference.seed)
        columns = (buffer.observations, buffer.actions, buffer.next_observations)
        tensors = [torch.tensor(c, dtype=torch.float32) for c in columns]
        self.train = [t[train] for t in tensors]
        self.val = [t[val] for t in tensors]
        torch.manual_seed(0)
        model = AESINDyC(self.architecture)
        model.set_normalisation(self.train[0], self.train[1])
        self.start = {k: v.clone() for k, v in model.state_dict().items()}

    def model(self) -> AESINDyC:
        """A model at the initial weights."""
        model = AESINDyC(self.architecture)
        model.load_state_dict(self.start)
        return model

    def error(self, model: AESINDyC) -> float:
        """Held-out one-step error of ``model`` on the validation transitions."""
        obs, actions, next_obs = self.val
        with torch.no_grad():
            return normalised_error(next_obs, model.predict(obs, actions))


def minibatch_fit(
    problem: Problem,
    model: AESINDyC,
    gradients: Gradients,
    epochs: int,
    batch: int = 64,
    lr: float = 1e-3,
) -> tuple[float, int, float]:
    """Adam over shuffled minibatches: the wall time, the steps, the median epoch's per step.

    ``gradients(obs, actions, next_obs)`` fills the parameters' ``.grad`` (after
    ``zero_grad``); the norm is clipped at 1, as in the library's fit.
    """
    obs, actions, next_obs = problem.train
    params = list(model.parameters())
    optimiser = torch.optim.Adam(params, lr=lr, fused=True)
    generator = torch.Generator().manual_seed(0)
    steps = 0
    tic = time.perf_counter()
    model.train()
    epoch_times = []
    for _ in range(epochs):
        epoch_tic = time.perf_counter()
        order = torch.randperm(len(obs), generator=generator)
        for start in range(0, len(order), batch):
            rows = order[start : start + batch]
            optimiser.zero_grad(set_to_none=True)
            gradients(obs[rows], actions[rows], next_obs[rows])
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            optimiser.step()
            steps += 1
        epoch_times.append(time.perf_counter() - epoch_tic)
    model.eval()
    per_step = float(np.median(epoch_times)) * epochs / steps
    return time.perf_counter() - tic, steps, per_step


def backward(loss: Loss) -> Gradients:
    """Gradients by autograd: ``loss(...).backward()``."""
    return lambda o, a, n: loss(o, a, n).backward()


class _LossOf(torch.nn.Module):
    """The paper's loss of a model as a module, for ``torch.func.functional_call``."""

    def __init__(self, model: AESINDyC) -> None:
        super().__init__()
        self.model = model

    def forward(self, o: torch.Tensor, a: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        return loss_terms(self.model, o, a, n, LossWeights()).total


def functional(model: AESINDyC) -> Gradients:
    """Gradients by ``torch.func.grad_and_value`` over the parameters as a dict."""
    module = _LossOf(model)
    named = dict(module.named_parameters())
    buffers = dict(module.named_buffers())

    def total(params: dict[str, torch.Tensor], *batch: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(module, {**params, **buffers}, batch)

    grad_and_value = torch.func.grad_and_value(total)

    def gradients(o: torch.Tensor, a: torch.Tensor, n: torch.Tensor) -> None:
        detached = {k: v.detach() for k, v in named.items()}
        grads, _ = grad_and_value(detached, o, a, n)
        for name, p in named.items():
            p.grad = grads[name]

    return gradients


def lbfgs_fit(problem: Problem, model: AESINDyC, iterations: int) -> tuple[float, int, float]:
    """Full-batch L-BFGS, strong Wolfe line search: wall time, evaluations, per evaluation."""
    obs, actions, next_obs = problem.train
    weights = LossWeights()
    optimiser = torch.optim.LBFGS(
        list(model.parameters()),
        lr=1.0,
        max_iter=iterations,
        history_size=20,
        line_search_fn="strong_wolfe",
    )
    evaluations = 0

    def closure() -> torch.Tensor:
        nonlocal evaluations
        evaluations += 1
        optimiser.zero_grad()
        total = loss_terms(model, obs, actions, next_obs, weights).total
        total.backward()
        return total

    tic = time.perf_counter()
    model.train()
    optimiser.step(closure)
    model.eval()
    seconds = time.perf_counter() - tic
    return seconds, evaluations, seconds / evaluations


def row(name: str, result: tuple[float, int, float], error: float, reference: float) -> str:
    seconds, steps, per_step = result
    return (
        f"| {name} | {seconds:.2f} s | {seconds / reference:.2f} | {steps} | "
        f"{1e3 * per_step:.3f} ms | {error:.4f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=100)
    args = parser.parse_args()
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="inductor-")
    torch.set_num_threads(1)
    problem = Problem()
    weights = LossWeights()
    lines = [
        f"The paper's refit, {args.epochs} epochs on {len(problem.buffer)} Burgers FO "
        "transitions, one thread, one run:",
        "",
        "| method | wall time | / eager | optimiser steps or loss evaluations | per step "
        "(median epoch) | held-out one-step error |",
        "|---|---|---|---|---|---|",
    ]
    results: list[tuple[str, tuple[float, int, float], float]] = []

    def eager_loss(model: AESINDyC) -> Loss:
        return lambda o, a, n: loss_terms(model, o, a, n, weights).total

    model = problem.model()
    results.append(
        ("eager", minibatch_fit(problem, model, backward(eager_loss(model)), args.epochs), 0.0)
    )
    results[-1] = (*results[-1][:2], problem.error(model))
    steps = results[0][1][1]
    tic = time.perf_counter()
    library = Surrogate("burgers-fo", seed=0, num_threads=1, epochs=args.epochs)
    library.fit(problem.buffer)
    seconds = time.perf_counter() - tic
    results.append(
        ("`Surrogate.fit`", (seconds, steps, seconds / steps), library.result_.one_step_error)
    )
    for cache in ("cold", "warm"):
        torch._dynamo.reset()
        model = problem.model()
        compiled = torch.compile(eager_loss(model), dynamic=False)
        fit = minibatch_fit(problem, model, backward(compiled), args.epochs)
        results.append((f"`torch.compile`, {cache} cache", fit, problem.error(model)))
    model = problem.model()
    fit = minibatch_fit(problem, model, functional(model), args.epochs)
    results.append(("`torch.func`", fit, problem.error(model)))
    tic = time.perf_counter()
    lr = 1e-3 * 8**0.5
    library = Surrogate(
        "burgers-fo", batch_size=512, lr=lr, seed=0, num_threads=1, epochs=args.epochs
    ).fit(problem.buffer)
    seconds, steps = time.perf_counter() - tic, args.epochs * -(-len(problem.train[0]) // 512)
    results.append(
        (
            "`Surrogate.fit`, minibatch 512",
            (seconds, steps, seconds / steps),
            library.result_.one_step_error,
        )
    )
    model = problem.model()
    fit = lbfgs_fit(problem, model, 300)
    results.append(("L-BFGS, full batch", fit, problem.error(model)))
    reference = results[0][1][0]
    for name, fit, error in results:
        lines.append(row(name, fit, error, reference))
    print("\n".join(lines))
    if not np.isfinite([r[2] for r in results]).all():
        print("note: a row's error is not finite (that method diverged)")


if __name__ == "__main__":
    main()
