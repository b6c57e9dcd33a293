"""Fitting an AE+SINDy-C surrogate to a transition buffer (sklearn-style estimator).

``Surrogate(architecture).fit(buffer)`` trains with Adam (lr 1e-3), minibatches of 64,
100 epochs, gradient-norm clipping at 1.0 and an episode-wise 80/20 split, keeps the weights
of the best validation loss, and reports the loss terms, the held-out one-step and 20-step
rollout errors (normalised by the targets' variance: predicting their mean scores 1) and the
wall time. Calling ``fit`` again warm-starts from the current weights, as the Dyna loop does
after each collection. Everything is seeded and deterministic on the CPU.

``Surrogate(method="output-error")`` fits by output error instead
(:mod:`symctl.surrogate.output_error`): full-batch iterations on windows of ``horizon``
transitions, each window's initial latent state estimated with the model, so that sensor
noise does not bias the latent map.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from symctl.data.buffer import TransitionBuffer
from symctl.errors import (
    ActionError,
    DataError,
    DivergenceError,
    NotFittedError,
    ObservationError,
    UnknownNameError,
)
from symctl.surrogate.autoencoder import ZERO_AT_ZERO
from symctl.surrogate.init import INITIALISATIONS, init_instrumental, init_predictive
from symctl.surrogate.losses import LossTerms, LossWeights, loss_terms
from symctl.surrogate.model import ARCHITECTURES, AESINDyC, Architecture
from symctl.surrogate.output_error import OutputErrorFit, fit_output_error

__all__ = ["FIT_METHODS", "FitResult", "Surrogate", "normalised_error"]

FIT_METHODS = ("gradient", "output-error")
"""Values of ``Surrogate(method=...)``: the paper's minibatch loss, or output error."""

logger = logging.getLogger(__name__)

#: Gauss-Newton steps on the windows' initial states before every output-error fit
#: (:class:`~symctl.surrogate.output_error.OutputErrorFit`): started from the encoder's
#: shrunk estimate, the joint steps of a short warm refit weaken the actuators (the deployed
#: nu = 1 FO model's mean gain 0.63 of the truth, against 1.14 before its thresholding's
#: refits); one step is exact for a linear latent map.
STATE_STEPS = 2
Callback = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class FitResult:
    """What one call of :meth:`Surrogate.fit` measured.

    Attributes
    ----------
    epochs : int
        Epochs run.
    best_epoch : int
        Epoch (0-based, within this fit) whose weights were kept.
    train, validation : dict of str to float
        Loss terms (:class:`~symctl.surrogate.losses.LossTerms`) at the best epoch.
    one_step_error : float
        Held-out one-step error ``sum |x' - x'_hat|^2 / sum |x' - mean x'|^2``.
    rollout_error : float or None
        The same over ``rollout_horizon``-step latent rollouts of held-out episodes (``inf``
        if a rollout blew up; None when no held-out episode is that long).
    rollout_horizon : int
    wall_time_s : float
    n_train, n_validation : int
        Transitions in the two parts of the split.
    diverged : bool
        Whether the loss became non-finite (the training loss of a minibatch, or the
        validation loss of an epoch); the fit then stopped and restored the weights of its
        best finite epoch, or the weights it started from when no epoch ended finite
        (``best_epoch == -1``, as for a fit of ``epochs = 0``, which keeps its start).
    diverged_epoch : int or None
        The epoch (0-based, within this fit) in which the loss became non-finite.
    """

    epochs: int
    best_epoch: int
    train: dict[str, float]
    validation: dict[str, float]
    one_step_error: float
    rollout_error: float | None
    rollout_horizon: int
    wall_time_s: float
    n_train: int
    n_validation: int
    diverged: bool = False
    diverged_epoch: int | None = None


def normalised_error(target: torch.Tensor, prediction: torch.Tensor) -> float:
    """``sum |target - prediction|^2 / sum |target - mean(target)|^2`` over all but the last axis.

    A non-finite prediction (a rollout that blew up) gives ``inf``. The sums are taken in
    float64, so data of a large scale do not overflow them.
    """
    if not torch.isfinite(prediction).all():
        return float("inf")
    width = target.shape[-1]
    flat_t, flat_p = target.reshape(-1, width), prediction.reshape(-1, width)
    # in blocks of rows, so that each block's float64 copy stays in the cache (a held-out
    # rollout of the cavity is 18,000 rows of 882 sensors)
    rows = max(1, (1 << 16) // width)
    blocks = [slice(i, i + rows) for i in range(0, len(flat_t), rows)]
    total = torch.zeros(width, dtype=torch.float64)
    for block in blocks:
        total += flat_t[block].double().sum(0)
    mean = total / max(len(flat_t), 1)
    spread = error = torch.zeros((), dtype=torch.float64)
    for block in blocks:
        t = flat_t[block].double()
        spread = spread + ((t - mean) ** 2).sum()
        error = error + ((t - flat_p[block].double()) ** 2).sum()
    return float(error / spread.clamp_min(1e-30))


def stable_split(
    buffer: TransitionBuffer, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Train/validation transition indices, whole episodes on one side, stable across refits.

    Episode ``e`` is held out when ``default_rng([seed, e]).random() < val_fraction``, so an
    episode keeps its side as the buffer grows or drops old data (a warm-started model is
    never validated on what it trained on). When that leaves one side empty (few episodes),
    the buffer's seeded permutation split decides, by episode where there are at least two.
    """
    ids = buffer.episode_ids
    episodes = np.unique(ids)
    held = np.array(
        [np.random.default_rng([seed, int(e)]).random() < val_fraction for e in episodes]
    )
    if 0 < held.sum() < len(episodes):
        val = np.isin(ids, episodes[held])
        return np.flatnonzero(~val), np.flatnonzero(val)
    if len(episodes) >= 2:
        return buffer.split_episodes(val_fraction, seed=seed)
    return buffer.split(val_fraction, seed=seed)


class _Data:
    """A buffer as float32 tensors; with ``surrogate``, also its split and sequence runs."""

    def __init__(self, buffer: TransitionBuffer, surrogate: Surrogate | None = None) -> None:
        columns = {
            "observations": buffer.observations,
            "actions": buffer.actions,
            "next_observations": buffer.next_observations,
        }
        tensors = {}
        for name, column in columns.items():
            tensor = torch.tensor(column, dtype=torch.float32)
            if not torch.isfinite(tensor).all():
                bad = torch.nonzero(~torch.isfinite(tensor))[0].tolist()
                raise DataError(
                    f"the buffer's {name} are not finite in float32 (first at index {bad}, "
                    f"value {column[tuple(bad)]!r}); drop diverged or out-of-range data before "
                    "fitting"
                )
            tensors[name] = tensor
        self.obs, self.actions = tensors["observations"], tensors["actions"]
        self.next_obs = tensors["next_observations"]
        if surrogate is None:
            return
        train, val = stable_split(buffer, surrogate.val_fraction, surrogate.seed)
        self.train, self.val = torch.as_tensor(train), torch.as_tensor(val)
        self.train_runs = self.val_runs = None
        horizon = surrogate.weights.horizon
        if surrogate.weights.multistep > 0:
            self.train_runs = buffer.sequences(horizon, train)
            self.val_runs = buffer.sequences(horizon, val)
            if len(self.train_runs) == 0 or len(self.val_runs) == 0:
                raise DataError(
                    f"the multi-step loss needs runs of {horizon} transitions in both parts of "
                    "the split; collect longer episodes or lower LossWeights.horizon"
                )
        self.rollout_runs = buffer.sequences(surrogate.rollout_horizon, val)

    def sequences(self, runs: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Observations (S, H + 1, n_obs) and actions (S, H, n_u) of transition runs ``runs``."""
        idx = torch.as_tensor(runs)
        return torch.cat([self.obs[idx[:, :1]], self.next_obs[idx]], dim=1), self.actions[idx]


class Surrogate:
    """AE+SINDy-C surrogate fitted to real transitions.

    Parameters
    ----------
    architecture : Architecture or str
        Model sizes (or a key of :data:`~symctl.surrogate.model.ARCHITECTURES`).
    weights : LossWeights
        Loss weights (default: the paper's loss).
    lr, batch_size, epochs, grad_clip : float, int, int, float
        Adam learning rate, minibatch size, epochs per ``fit``, gradient-norm clip. With a
        data-driven ``init``, ``epochs = 0`` keeps the initialisation itself (the linear
        model of the data, no gradient steps).
    val_fraction : float
        Fraction of episodes held out for validation and the reported errors.
    rollout_horizon : int
        Steps of the reported rollout error.
    seed : int
        Seeds the initial weights, the split and the minibatch order.
    num_threads : int or None
        PyTorch intra-op threads during ``fit`` (restored afterwards). The networks are tiny,
        so one thread is fastest, and it keeps a fit from slowing to a crawl when another
        process holds a core (two threads beside a busy process were many times slower).
        ``None`` leaves PyTorch's setting alone.

    init : {"random", "predictive", "instrumental"}
        How the first ``fit`` initialises the model: PyTorch's random weights (with the
        identity on the linear state terms of Xi), or the linear model of the training data
        (:mod:`symctl.surrogate.init`: the persistent directions of the observations, the
        action directions that move them, and the linear Xi, by least squares for
        ``predictive`` and by instrumental variables, which sensor noise does not bias, for
        ``instrumental``), which keeps a fit on noisy data from starting in the basin where
        the latent state is noise and the model ignores the actuators.
    warm_start_refits : bool
        Whether a refit continues from the current model (the paper's warm start) or starts
        again from the initialisation on the whole buffer (``False``; with ``epochs = 0``
        and a data-driven ``init`` this re-estimates the linear model on all the data
        every time). Thresholding always refits from the current model, its mask kept.
    method : {"gradient", "output-error"}
        The paper's minibatch loss (``weights``), or the output-error fit
        (:func:`~symctl.surrogate.output_error.fit_output_error`) on the training episodes:
        ``epochs`` full-batch iterations at ``lr`` on windows of ``weights.horizon``
        transitions (starting every half window), with ``weights.sparsity`` on
        the L1 norm of Xi; the other weights are not used.
    refit_epochs : int or None
        Epochs (iterations) of a warm-started refit, which starts near its answer (default:
        ``epochs``).
    hold_mean : bool
        With a conserved mean, linear autoencoders and the output-error fit: hold the
        conserved coordinate to be exactly the observations' mean
        (:attr:`OutputErrorFit.hold_mean`). Right where the observations' mean is the
        conserved quantity itself (sensors at every grid point); ``make_surrogate`` sets it
        there.

    Notes
    -----
    The input normalisation of both autoencoders is set from the training part of the data
    of the first ``fit``; a feature whose spread is below 1e-3 of the mean spread is scaled
    by that floor instead of its own spread.

    Attributes
    ----------
    model_ : AESINDyC
        The fitted model (after :meth:`fit`).
    history_ : list of dict
        Per epoch of every fit: ``{"epoch", "train": {...}, "validation": {...}}``.
    result_ : FitResult
        What the last ``fit`` measured.
    """

    model_: AESINDyC
    history_: list[dict[str, Any]]
    result_: FitResult

    def __init__(
        self,
        architecture: Architecture | str,
        weights: LossWeights | None = None,
        lr: float = 1e-3,
        batch_size: int = 64,
        epochs: int = 100,
        grad_clip: float = 1.0,
        val_fraction: float = 0.2,
        rollout_horizon: int = 20,
        seed: int = 0,
        num_threads: int | None = 1,
        init: str = "random",
        warm_start_refits: bool = True,
        method: str = "gradient",
        refit_epochs: int | None = None,
        hold_mean: bool = False,
    ) -> None:
        if method not in FIT_METHODS:
            raise UnknownNameError("surrogate fit method", method, FIT_METHODS)
        if refit_epochs is not None and refit_epochs < 1:
            raise ValueError(f"refit_epochs must be >= 1, got {refit_epochs}")
        if method == "output-error" and epochs < 1:
            raise ValueError("the output-error fit needs epochs >= 1 (its iterations)")
        if method == "gradient" and refit_epochs is not None:
            raise ValueError("refit_epochs is the output-error fit's; the gradient fit has epochs")
        if batch_size < 1 or epochs < 0 or lr <= 0 or grad_clip <= 0 or rollout_horizon < 1:
            raise ValueError(
                "need batch_size >= 1, epochs >= 0, lr > 0, grad_clip > 0 and "
                f"rollout_horizon >= 1; got {batch_size}, {epochs}, {lr}, {grad_clip}, "
                f"{rollout_horizon}"
            )
        if epochs == 0 and init == "random":
            raise ValueError("epochs = 0 keeps the initialisation: it needs a data-driven init")
        if epochs == 0 and warm_start_refits:
            raise ValueError(
                "epochs = 0 with warm-started refits never changes the model: set "
                "warm_start_refits=False so that refits re-estimate it"
            )
        if isinstance(architecture, str):
            if architecture not in ARCHITECTURES:
                raise UnknownNameError("architecture", architecture, ARCHITECTURES)
            architecture = ARCHITECTURES[architecture]
        if (
            architecture.conserved_mean
            and method == "output-error"
            and architecture.activation not in ZERO_AT_ZERO
        ):
            raise ValueError(
                "the output-error fit keeps a conserved mean exact by keeping the zero biases "
                "of the autoencoders, which holds the zero field at latent zero only for units "
                f"with act(0) = 0 ({', '.join(ZERO_AT_ZERO)}), not {architecture.activation!r}"
            )
        if architecture.conserved_mean and (
            init != "instrumental" or (epochs and method == "gradient")
        ):
            raise ValueError(
                "a conserved mean is set by the instrumental initialisation and kept by the "
                "output-error fit or without gradient steps: it needs init='instrumental' and "
                f"epochs=0 or method='output-error', got {init!r}, {epochs} and {method!r}"
            )
        if hold_mean and not (
            architecture.conserved_mean
            and method == "output-error"
            and architecture.activation == "identity"
        ):
            raise ValueError(
                "hold_mean holds a conserved mean's coordinate in the output-error fit of linear "
                "autoencoders: it needs conserved_mean, method='output-error' and the identity "
                f"activation, got {architecture.conserved_mean}, {method!r} and "
                f"{architecture.activation!r}"
            )
        self.architecture = architecture
        self.weights = weights or LossWeights()
        self.lr, self.batch_size, self.epochs, self.grad_clip = lr, batch_size, epochs, grad_clip
        self.val_fraction, self.rollout_horizon, self.seed = val_fraction, rollout_horizon, seed
        self.num_threads = num_threads
        if init not in INITIALISATIONS:
            raise UnknownNameError("surrogate initialisation", init, INITIALISATIONS)
        self.init = init
        self.warm_start_refits = warm_start_refits
        self.method, self.refit_epochs = method, refit_epochs
        self.hold_mean = hold_mean
        self._n_fits = 0

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` has run."""
        return hasattr(self, "model_")

    @property
    def n_fits_(self) -> int:
        """Fits run so far; with ``seed`` it seeds the next fit's random stream."""
        return self._n_fits

    def warm_start(self, model: AESINDyC, n_fits: int = 0) -> Surrogate:
        """Continue from a fitted ``model`` (one loaded from a run, say); returns ``self``.

        The next warm-started :meth:`fit` (every fit, unless ``warm_start_refits`` is off;
        then only thresholding's) continues from it. ``n_fits`` is the number of fits the model
        has had (:attr:`n_fits_` when it was saved): the next fit then draws the same random
        stream as it would have in the original surrogate, so refitting a saved model
        repeats the original refit exactly.
        """
        if n_fits < 0:
            raise ValueError(f"n_fits must be >= 0, got {n_fits}")
        self.model_, self.history_, self._n_fits = model, [], int(n_fits)
        return self

    def _check_fitted(self) -> AESINDyC:
        if not self.is_fitted:
            raise NotFittedError("this Surrogate is not fitted yet; call fit(buffer) first")
        return self.model_

    def fit(
        self,
        buffer: TransitionBuffer,
        callback: Callback | None = None,
        warm: bool | None = None,
    ) -> Surrogate:
        """Fit (or, when fitted, refit) the surrogate on ``buffer``.

        Parameters
        ----------
        buffer : TransitionBuffer
            Real transitions; its widths must match the architecture.
        callback : callable, optional
            Called after every epoch with that epoch's entry of :attr:`history_`.
        warm : bool, optional
            Whether a refit continues from the current model (its mask kept) or starts from
            the initialisation; default ``warm_start_refits``. A first fit always starts
            from the initialisation.

        Returns
        -------
        Surrogate
            ``self``.
        """
        threads = torch.get_num_threads()
        if self.num_threads is not None:
            torch.set_num_threads(self.num_threads)
        try:
            return self._fit(buffer, callback, self.warm_start_refits if warm is None else warm)
        finally:
            torch.set_num_threads(threads)

    @staticmethod
    def _check_widths(n_obs: int, n_actions: int, model: AESINDyC) -> None:
        arch = model.architecture
        if (n_obs, n_actions) != (arch.n_obs, arch.n_actions):
            raise DataError(
                f"got observations of width {n_obs} and actions of width {n_actions}; the "
                f"architecture expects {arch.n_obs} and {arch.n_actions}"
            )

    def _new_model(self) -> AESINDyC:
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            return AESINDyC(self.architecture)

    def _fit(self, buffer: TransitionBuffer, callback: Callback | None, warm: bool) -> Surrogate:
        tic = time.perf_counter()
        fresh = not self.is_fitted or not warm
        model = self._new_model() if fresh else self.model_
        self._check_widths(buffer.n_obs, buffer.n_actions, model)
        if len(buffer) < 2:
            raise DataError(
                f"need at least 2 transitions to fit, the buffer holds {len(buffer)}; collect "
                "real data (a warm-up) first"
            )
        data = _Data(buffer, self)
        if fresh:
            model.set_normalisation(data.obs[data.train], data.actions[data.train])
            if self.init == "predictive":
                init_predictive(
                    model, data.obs[data.train], data.actions[data.train], data.next_obs[data.train]
                )
            elif self.init == "instrumental":
                init_instrumental(model, buffer, data.train.numpy())
            model.project_coefficients()
            self.model_, self.history_ = model, []
        if self.method == "output-error":
            return self._fit_output_error(data, buffer, fresh, tic)
        streams = np.random.SeedSequence([self.seed, self._n_fits])  # one per seed and refit
        generator = torch.Generator().manual_seed(int(streams.generate_state(1)[0]))
        runs_rng = np.random.default_rng(streams)
        params = list(model.parameters())  # (listed once: the traversal costs per step)
        optimiser = torch.optim.Adam(params, lr=self.lr, fused=True)  # one kernel per step
        # the weights the fit starts from are the fallback if no epoch ends finite
        best: tuple[float, int, dict[str, Any], dict[str, float], dict[str, float]] = (
            np.inf,
            -1,
            copy.deepcopy(model.state_dict()),
            {},
            {},
        )
        diverged_epoch: int | None = None
        epoch = -1
        for epoch in range(self.epochs):
            model.train()
            order = data.train[torch.randperm(len(data.train), generator=generator)]
            sums: dict[str, float] = {}
            for start in range(0, len(order), self.batch_size):
                rows = order[start : start + self.batch_size]
                terms = self._loss(data, rows, data.train_runs, runs_rng)
                if not torch.isfinite(terms.total):
                    diverged_epoch = epoch
                    break
                optimiser.zero_grad(set_to_none=True)
                terms.total.backward()
                torch.nn.utils.clip_grad_norm_(params, self.grad_clip)
                optimiser.step()
                model.project_coefficients()  # an energy-preserving library's constraint
                for key, value in terms.item().items():
                    sums[key] = sums.get(key, 0.0) + value * len(rows) / len(order)
            if diverged_epoch is not None:
                break
            model.eval()
            with torch.no_grad():
                val_terms = self._loss(data, data.val, data.val_runs, None).item()
            entry = {"epoch": len(self.history_), "train": sums, "validation": val_terms}
            self.history_.append(entry)
            if not np.isfinite(val_terms["total"]):
                diverged_epoch = epoch
            elif best[1] < 0 or val_terms["total"] < best[0]:
                best = (
                    val_terms["total"],
                    epoch,
                    copy.deepcopy(model.state_dict()),
                    sums,
                    val_terms,
                )
            if callback is not None:  # after the copy: a callback cannot change what is kept
                callback(entry)
            if diverged_epoch is not None:
                break
        if diverged_epoch is not None:
            logger.warning(
                "the surrogate loss became non-finite in epoch %d; restored the weights of %s",
                diverged_epoch,
                f"epoch {best[1]}" if best[1] >= 0 else "the start of the fit",
            )
        model.load_state_dict(best[2])
        model.eval()
        if self.epochs == 0:  # the initialisation is the model: its validation terms
            with torch.no_grad():
                best = (*best[:3], {}, self._loss(data, data.val, data.val_runs, None).item())
        return self._record(data, tic, epoch + 1, best[1], best[3], best[4], diverged_epoch)

    def _record(
        self,
        data: _Data,
        tic: float,
        epochs: int,
        best_epoch: int,
        train: dict[str, float],
        validation: dict[str, float],
        diverged_epoch: int | None,
    ) -> Surrogate:
        """Count the fit, measure the held-out errors and store :attr:`result_`."""
        self._n_fits += 1
        one_step, rollout = self._errors(data)
        self.result_ = FitResult(
            epochs=epochs,
            best_epoch=best_epoch,
            train=train,
            validation=validation,
            one_step_error=one_step,
            rollout_error=rollout,
            rollout_horizon=self.rollout_horizon,
            wall_time_s=time.perf_counter() - tic,
            n_train=len(data.train),
            n_validation=len(data.val),
            diverged=diverged_epoch is not None,
            diverged_epoch=diverged_epoch,
        )
        return self

    def _fit_output_error(
        self, data: _Data, buffer: TransitionBuffer, fresh: bool, tic: float
    ) -> Surrogate:
        """The ``method="output-error"`` fit on the training episodes, then the same records."""
        model = self.model_
        iterations = self.epochs if fresh or self.refit_epochs is None else self.refit_epochs
        horizon = self.weights.horizon
        settings = OutputErrorFit(
            horizon=horizon,
            stride=max(1, horizon // 2),
            iterations=iterations,
            lr=self.lr,
            sparsity=self.weights.sparsity,
            state_steps=STATE_STEPS,
            hold_mean=self.hold_mean,
        )
        train: dict[str, float] = {}
        diverged_at: int | None = None
        try:
            result = fit_output_error(model, buffer, data.train.numpy(), settings)
            train = {"output": result.output_error, "encoder": result.encoder_error}
            diverged_at = result.diverged_iteration
            if diverged_at is not None:
                logger.warning(
                    "the output-error loss became non-finite at iteration %d; kept the "
                    "iterate before it",
                    diverged_at,
                )
        except DivergenceError as err:  # left where it started
            logger.warning("%s", err)
            diverged_at = 0
        model.eval()
        with torch.no_grad():
            validation = self._loss(data, data.val, data.val_runs, None).item()
        if diverged_at is None:
            return self._record(data, tic, iterations, iterations - 1, train, validation, None)
        # diverged at iteration k: the k-th step was undone, the iterate of step k - 1 kept
        best = max(diverged_at - 2, -1)
        return self._record(data, tic, diverged_at, best, train, validation, diverged_at)

    def _loss(
        self,
        data: _Data,
        rows: torch.Tensor,
        runs: np.ndarray | None,
        rng: np.random.Generator | None,
    ) -> LossTerms:
        """Loss terms of transitions ``rows`` and, for the multi-step term, of sequence runs.

        As many runs as ``rows`` are drawn with ``rng``, or all of ``runs`` when it is None.
        """
        sequences = None
        if runs is not None:
            picked = (
                runs if rng is None else runs[rng.integers(0, len(runs), min(len(rows), len(runs)))]
            )
            sequences = data.sequences(picked)
        return loss_terms(
            self.model_,
            data.obs[rows],
            data.actions[rows],
            data.next_obs[rows],
            self.weights,
            sequences,
        )

    def _errors(
        self, data: _Data, rows: torch.Tensor | None = None, runs: np.ndarray | None = None
    ) -> tuple[float, float | None]:
        """One-step error on ``rows`` and rollout error on ``runs`` (default: held out)."""
        model = self.model_
        rows = data.val if rows is None else rows
        runs = data.rollout_runs if runs is None else runs
        with torch.no_grad():
            prediction = model.predict(data.obs[rows], data.actions[rows])
            one_step = normalised_error(data.next_obs[rows], prediction)
            if len(runs) == 0:
                return one_step, None
            obs, actions = data.sequences(runs)
            z = model.rollout(model.encode(obs[:, 0]), actions)
            return one_step, normalised_error(obs[:, 1:], model.decode(z))

    def held_out_errors(self, buffer: TransitionBuffer) -> tuple[float, float | None]:
        """One-step and rollout errors on the held-out episodes of ``buffer`` (its split)."""
        self._check_fitted()
        return self._errors(_Data(buffer, self))

    def score(self, buffer: TransitionBuffer, horizon: int | None = None) -> dict[str, Any]:
        """Errors of the fitted model on every transition and run of another buffer.

        Returns
        -------
        dict
            ``one_step_error``, ``rollout_error`` (None when no episode has ``horizon``
            transitions) and ``rollout_horizon``, normalised as in :class:`FitResult`.
        """
        model = self._check_fitted()
        self._check_widths(buffer.n_obs, buffer.n_actions, model)
        horizon = self.rollout_horizon if horizon is None else horizon
        data = _Data(buffer)
        everything = torch.arange(len(buffer))
        one_step, rollout = self._errors(data, everything, buffer.sequences(horizon))
        return {"one_step_error": one_step, "rollout_error": rollout, "rollout_horizon": horizon}

    def predict(self, observations: Any, actions: Any) -> np.ndarray:
        """One-step predictions ``(B, n_obs)`` for observations ``(B, n_obs)`` and actions."""
        model = self._check_fitted()
        x = torch.as_tensor(np.asarray(observations), dtype=torch.float32)
        u = torch.as_tensor(np.asarray(actions), dtype=torch.float32)
        if x.ndim != 2 or u.ndim != 2 or len(x) != len(u):
            raise ValueError(
                f"need (B, n_obs) and (B, n_actions), got {tuple(x.shape)}, {tuple(u.shape)}"
            )
        self._check_widths(x.shape[1], u.shape[1], model)
        if not torch.isfinite(x).all():
            raise ObservationError("observations must be finite (in float32)")
        if not torch.isfinite(u).all():
            raise ActionError("actions must be finite (in float32)")
        with torch.no_grad():
            return model.predict(x, u).numpy().astype(np.float64)
