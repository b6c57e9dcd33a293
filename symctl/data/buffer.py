"""The transition buffer that holds the real-environment data a surrogate is fitted on.

Two parts, in this order: **warm-up** (off-policy, random-action) transitions, never dropped,
and **on-policy** transitions, first in first out beyond ``capacity``. Data arrive as whole
episodes ``o_0 .. o_T``, ``u_0 .. u_{T-1}`` and are stored as the ``T`` transitions
:math:`(o_t, u_t, o_{t+1})` with their episode id and step ``t``. No transition crosses an
episode boundary, and within an episode the observation ending transition ``t`` is bit for bit
the one starting ``t + 1`` (each episode's observations are kept once). ``save`` writes a
plain, uncompressed ``.npz`` atomically (a temporary file renamed onto the name) that
``load`` reads without pickle, checking every array's declared size against the archive
before reading it.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symctl.artifacts import atomic_write, check_npz

__all__ = ["BufferFileError", "TransitionBuffer", "TransitionDataError", "WarmupFullError"]

FORMAT_VERSION = 1
_COLUMNS = ("observations", "actions", "next_observations", "episode_ids", "steps", "is_warmup")
_SCALARS = ("format_version", "n_obs", "n_actions", "capacity", "warmup_capacity", "next_id")


class TransitionDataError(ValueError):
    """Episode data given to a :class:`TransitionBuffer` have a wrong shape or are not finite."""


class WarmupFullError(ValueError):
    """A warm-up episode does not fit into the remaining ``warmup_capacity``."""


class BufferFileError(ValueError):
    """A file given to :meth:`TransitionBuffer.load` is not a valid saved buffer."""


@dataclass(frozen=True, eq=False)
class _Episode:
    obs: NDArray[np.float64]  # (T + 1, n_obs): o_first .. o_T
    actions: NDArray[np.float64]  # (T, n_actions)
    episode_id: int
    first_step: int

    def __len__(self) -> int:
        return len(self.actions)


def _as_rows(name: str, x: ArrayLike, width: int) -> NDArray[np.float64]:
    """Copy ``x`` into a finite float64 array of shape ``(n, width)``, or raise."""
    try:
        a = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TransitionDataError(f"{name} must be a numeric array: {err}") from None
    if a.ndim != 2 or a.shape[1] != width:
        raise TransitionDataError(f"{name} must have shape (n, {width}), got {a.shape}")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i = tuple(int(j) for j in bad[0])
        raise TransitionDataError(
            f"{name} must be finite, got {a[i]} at index {i}; drop diverged steps before adding"
        )
    return a


def _count(name: str, value: int, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _split(items: NDArray, val_fraction: float, seed: int, what: str) -> tuple[NDArray, NDArray]:
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction must lie in (0, 1), got {val_fraction}")
    n = len(items)
    if n < 2:
        raise ValueError(f"a split needs at least 2 {what}, the buffer holds {n}")
    n_val = min(max(int(np.floor(val_fraction * n + 0.5)), 1), n - 1)
    perm = np.random.default_rng(seed).permutation(n)
    return np.sort(items[perm[n_val:]]), np.sort(items[perm[:n_val]])


def _column(name: str, doc: str) -> Any:
    return property(lambda self: self._columns()[name], doc=doc)


class TransitionBuffer:
    """Warm-up plus FIFO on-policy transitions of one environment, stored by episode.

    Parameters
    ----------
    n_obs, n_actions : int
        Widths of an observation and of an action.
    capacity : int, default 2400
        Most on-policy transitions kept; the oldest are dropped first, one at a time, so the
        oldest episode kept may have lost its first steps.
    warmup_capacity : int or None, default None
        Most warm-up transitions (``None``: unbounded). Warm-up data are never dropped; an
        episode that would overflow raises :class:`WarmupFullError`.

    Attributes
    ----------
    n_warmup, n_onpolicy : int
        Transitions held in each part; ``len(buffer)`` is their sum ``N``.
    observations, next_observations : ndarray of float64, shape (N, n_obs)
        The observation before and after each action.
    actions : ndarray of float64, shape (N, n_actions)
        The actions.
    episode_ids, steps : ndarray of int64, shape (N,)
        Each transition's episode id and step index within that episode.
    is_warmup : ndarray of bool, shape (N,)
        True for the first ``n_warmup`` transitions.

    Notes
    -----
    Rows list warm-up transitions first, then on-policy ones, each oldest first. The column
    arrays are built once after each change, are read-only, and are valid until the next
    ``add_*`` call (copy them to keep or modify them).

    Examples
    --------
    >>> buf = TransitionBuffer(n_obs=2, n_actions=1, capacity=3)
    >>> buf.add_episode(np.zeros((3, 2)), np.zeros((2, 1)), warmup=True)
    0
    >>> buf.add_episode(np.ones((5, 2)), np.ones((4, 1)))
    1
    >>> len(buf), buf.steps.tolist(), buf.episode_ids.tolist()
    (5, [0, 1, 1, 2, 3], [0, 0, 1, 1, 1])
    """

    def __init__(
        self, n_obs: int, n_actions: int, capacity: int = 2400, warmup_capacity: int | None = None
    ) -> None:
        self.n_obs = _count("n_obs", n_obs, 1)
        self.n_actions = _count("n_actions", n_actions, 1)
        self.capacity = _count("capacity", capacity, 0)
        self.warmup_capacity = (
            None if warmup_capacity is None else _count("warmup_capacity", warmup_capacity, 0)
        )
        self._warmup: list[_Episode] = []
        self._onpolicy: list[_Episode] = []
        self.n_warmup = self.n_onpolicy = self._next_id = 0
        self._cache: dict[str, NDArray] | None = None

    def __len__(self) -> int:
        return self.n_warmup + self.n_onpolicy

    def __repr__(self) -> str:
        return (
            f"TransitionBuffer(n_obs={self.n_obs}, n_actions={self.n_actions}, warm-up "
            f"{self.n_warmup}/{self.warmup_capacity}, on-policy {self.n_onpolicy}/{self.capacity})"
        )

    def add_episode(self, observations: ArrayLike, actions: ArrayLike, warmup: bool = False) -> int:
        """Add one episode (the data are copied) and return its id.

        Parameters
        ----------
        observations : array_like, shape (T + 1, n_obs)
            ``o_0 .. o_T``: the observation before the first action, then the one after each.
        actions : array_like, shape (T, n_actions)
            ``u_0 .. u_{T-1}``, ``T >= 1``.
        warmup : bool, default False
            Store the episode in the warm-up part.

        Returns
        -------
        int
            The episode id: 0, 1, 2, ... in the order of ``add_*`` calls, never reused.

        Raises
        ------
        TransitionDataError
            If a shape is wrong, ``T = 0``, or a value is NaN or infinite.
        WarmupFullError
            If ``warmup`` and the episode does not fit into ``warmup_capacity``.
        """
        obs = _as_rows("observations", observations, self.n_obs)
        act = _as_rows("actions", actions, self.n_actions)
        if len(act) == 0 or len(obs) != len(act) + 1:
            raise TransitionDataError(
                "an episode needs T >= 1 actions and T + 1 observations (o_0 .. o_T), "
                f"got {len(act)} actions and {len(obs)} observations"
            )
        self._check_room(len(act), warmup)
        self._append(_Episode(obs, act, self._next_id, 0), warmup)
        self._next_id += 1
        return self._next_id - 1

    def _check_room(self, n: int, warmup: bool) -> None:
        if warmup and self.warmup_capacity is not None:
            room = self.warmup_capacity - self.n_warmup
            if n > room:
                raise WarmupFullError(
                    f"the warm-up part has room for {room} of its {self.warmup_capacity} "
                    f"transitions, got {n}; raise warmup_capacity or add them as on-policy data"
                )

    def _append(self, episode: _Episode, warmup: bool) -> None:
        self._cache = None
        if warmup:
            self._warmup.append(episode)
            self.n_warmup += len(episode)
            return
        self._onpolicy.append(episode)
        self.n_onpolicy += len(episode)
        while self.n_onpolicy > self.capacity:  # FIFO, transition by transition
            old, k = self._onpolicy[0], self.n_onpolicy - self.capacity
            if k >= len(old):
                self._onpolicy.pop(0)
                self.n_onpolicy -= len(old)
            else:
                self._onpolicy[0] = _Episode(
                    old.obs[k:], old.actions[k:], old.episode_id, old.first_step + k
                )
                self.n_onpolicy -= k

    def _columns(self) -> dict[str, NDArray]:
        if self._cache is None:
            eps = self._warmup + self._onpolicy
            lengths = np.array([len(e) for e in eps], np.int64)
            first = np.array([e.first_step for e in eps], np.int64)
            starts = np.cumsum(lengths) - lengths  # row of each episode's first transition

            def rows(parts: list[NDArray], width: int) -> NDArray:
                return np.concatenate([np.empty((0, width)), *parts])

            self._cache = {
                "observations": rows([e.obs[:-1] for e in eps], self.n_obs),
                "actions": rows([e.actions for e in eps], self.n_actions),
                "next_observations": rows([e.obs[1:] for e in eps], self.n_obs),
                "episode_ids": np.repeat(np.array([e.episode_id for e in eps], np.int64), lengths),
                "steps": np.arange(len(self), dtype=np.int64) + np.repeat(first - starts, lengths),
            }
            self._cache["is_warmup"] = np.arange(len(self)) < self.n_warmup
            for array in self._cache.values():
                array.setflags(write=False)
        return self._cache

    observations = _column("observations", "ndarray, shape (N, n_obs): o_t of each transition.")
    actions = _column("actions", "ndarray, shape (N, n_actions): u_t of each transition.")
    next_observations = _column("next_observations", "ndarray, shape (N, n_obs): o_{t+1}.")
    episode_ids = _column("episode_ids", "ndarray of int64, shape (N,): episode ids.")
    steps = _column("steps", "ndarray of int64, shape (N,): step indices within the episodes.")
    is_warmup = _column("is_warmup", "ndarray of bool, shape (N,): warm-up transitions.")

    def split(self, val_fraction: float = 0.2, seed: int = 0) -> tuple[NDArray, NDArray]:
        """Split the transitions at random into training and validation indices.

        The first ``round(val_fraction * N)`` (halves up, clipped to ``[1, N - 1]``) of
        ``numpy.random.default_rng(seed).permutation(N)`` go to validation.

        Parameters
        ----------
        val_fraction : float, default 0.2
            Fraction for validation, in ``(0, 1)``.
        seed : int, default 0
            Seed of the permutation.

        Returns
        -------
        train, val : ndarray of int64
            Disjoint sorted indices that together cover ``0 .. N - 1``.
        """
        return _split(np.arange(len(self)), val_fraction, seed, "transitions")

    def split_episodes(self, val_fraction: float = 0.2, seed: int = 0) -> tuple[NDArray, NDArray]:
        """Split whole episodes into training and validation transition indices.

        As :meth:`split`, but over the episodes held (sorted by id): the fraction counts
        episodes, and all transitions of an episode land on its side.

        Parameters
        ----------
        val_fraction : float, default 0.2
            Fraction of the episodes for validation, in ``(0, 1)``.
        seed : int, default 0
            Seed of the permutation of the episodes.

        Returns
        -------
        train, val : ndarray of int64
            Disjoint sorted transition indices that together cover ``0 .. N - 1``.
        """
        _, val_ids = _split(np.unique(self.episode_ids), val_fraction, seed, "episodes")
        in_val = np.isin(self.episode_ids, val_ids)
        return np.flatnonzero(~in_val), np.flatnonzero(in_val)

    def sample(
        self, batch_size: int, rng: np.random.Generator, indices: ArrayLike | None = None
    ) -> dict[str, NDArray]:
        """Draw a random batch of transitions.

        Without replacement when ``batch_size`` does not exceed the pool, with replacement
        otherwise (so a small early buffer still gives full batches).

        Parameters
        ----------
        batch_size : int
            Number of transitions, ``>= 1``.
        rng : numpy.random.Generator
            The source of randomness; equal generator states give equal batches.
        indices : array_like of int, optional
            The pool to draw from (say, the training indices of :meth:`split`); default all.

        Returns
        -------
        dict of str to ndarray
            ``"indices"``, shape (batch_size,), and each column (``"observations"``, ...,
            ``"is_warmup"``) at them.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        batch_size = _count("batch_size", batch_size, 1)
        pool = np.arange(len(self)) if indices is None else self._check_indices(indices)
        if len(pool) == 0:
            raise ValueError("cannot sample from an empty buffer or an empty index set")
        idx = rng.choice(pool, size=batch_size, replace=batch_size > len(pool))
        return {"indices": idx, **{k: v[idx] for k, v in self._columns().items()}}

    def sequences(self, horizon: int, indices: ArrayLike | None = None) -> NDArray[np.int64]:
        """Every run of ``horizon`` consecutive transitions within one episode.

        Each row holds ``s, s + 1, ..., s + horizon - 1``, where every transition starts where
        the one before ended (same episode, next step).

        Parameters
        ----------
        horizon : int
            Length of a run, ``>= 1``.
        indices : array_like of int, optional
            Keep only runs that lie wholly inside these indices.

        Returns
        -------
        ndarray of int64, shape (M, horizon)
            The runs, ordered by their first index (``M = 0`` if there are none).
        """
        horizon = _count("horizon", horizon, 1)
        n = len(self)
        inside = np.ones(n, bool)
        if indices is not None:
            inside[:] = False
            inside[self._check_indices(indices)] = True
        ids, steps = self.episode_ids, self.steps
        link = (ids[1:] == ids[:-1]) & (steps[1:] == steps[:-1] + 1)  # i -> i + 1 continues
        # a run from s needs inside[s .. s+h-1] and link[s .. s+h-2]: no break in s .. s+h-2
        breaks = np.concatenate([[0], np.cumsum(~inside[:-1] | ~link)])
        s = np.arange(max(n - horizon + 1, 0))
        ok = (breaks[s + horizon - 1] == breaks[s]) & inside[s + horizon - 1]
        return s[ok, None] + np.arange(horizon, dtype=np.int64)

    def _check_indices(self, indices: ArrayLike) -> NDArray[np.int64]:
        idx = np.asarray(indices)
        if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise ValueError(f"indices must be a 1-d integer array, got {idx.dtype} {idx.shape}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise ValueError(f"indices must lie in [0, {len(self)}), got {idx.min()}..{idx.max()}")
        return idx.astype(np.int64)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the buffer to exactly ``path`` (no extension added) as an ``.npz`` file.

        Parameters
        ----------
        path : str or os.PathLike
            The file to write.
        """
        wcap = -1 if self.warmup_capacity is None else self.warmup_capacity
        values = (FORMAT_VERSION, self.n_obs, self.n_actions, self.capacity, wcap, self._next_id)
        payload: dict[str, Any] = {k: np.int64(v) for k, v in zip(_SCALARS, values, strict=True)}
        arrays = {**payload, **self._columns()}
        atomic_write(path, lambda f: np.savez(f, allow_pickle=False, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TransitionBuffer:
        """Read a buffer written by :meth:`save` (with ``allow_pickle=False``), checking it.

        Parameters
        ----------
        path : str or os.PathLike
            The ``.npz`` file.

        Returns
        -------
        TransitionBuffer
            A buffer equal to the saved one; new episode ids continue where it left off.

        Raises
        ------
        BufferFileError
            If the file is not a saved buffer of this format version: a key, dtype or shape
            differs, or the data break the buffer's invariants (order of the parts,
            capacities, contiguous episodes, consecutive steps, finite values).
        """
        try:
            check_npz(path)
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except Exception as err:  # zipfile, zlib, numpy and OS errors of a damaged file
            raise BufferFileError(f"{os.fspath(path)!r} is not a saved buffer: {err}") from None
        keys = set(_SCALARS + _COLUMNS)
        if set(data) != keys:
            raise BufferFileError(
                f"a saved buffer has the keys {sorted(keys)}; {os.fspath(path)!r} misses "
                f"{sorted(keys - set(data))} and adds {sorted(set(data) - keys)}"
            )
        for key in _SCALARS:
            if data[key].shape != () or data[key].dtype != np.int64:
                got = f"{data[key].dtype} {data[key].shape}"
                raise BufferFileError(f"{key} must be an int64 scalar, got {got}")
        version, n_obs, n_act, cap, wcap, next_id = (int(data[k]) for k in _SCALARS)
        if version != FORMAT_VERSION:
            raise BufferFileError(f"format version {FORMAT_VERSION} expected, got {version}")
        try:
            buf = cls(n_obs, n_act, cap, None if wcap == -1 else wcap)
            buf._restore(data, next_id)
        except ValueError as err:
            raise BufferFileError(f"{os.fspath(path)!r} holds an invalid buffer: {err}") from None
        return buf

    def _restore(self, data: dict[str, NDArray], next_id: int) -> None:
        n = len(data["steps"])
        widths = {"observations": self.n_obs, "actions": self.n_actions}
        widths["next_observations"] = self.n_obs
        for key in _COLUMNS:
            dtype = np.float64 if key in widths else np.bool_ if key == "is_warmup" else np.int64
            shape = (n, widths[key]) if key in widths else (n,)
            if data[key].dtype != dtype or data[key].shape != shape:
                got = f"{data[key].dtype} {data[key].shape}"
                raise ValueError(f"{key} must be {np.dtype(dtype)} {shape}, got {got}")
            if key in widths:
                _as_rows(key, data[key], widths[key])  # finite
        obs, nxt, ids, steps, warm = (data[k] for k in _COLUMNS if k != "actions")
        if n and (ids.min() < 0 or ids.max() >= next_id or steps.min() < 0):
            raise ValueError(f"episode ids must lie in [0, {next_id}) and steps be >= 0")
        bounds = [0, *(np.flatnonzero((ids[1:] != ids[:-1]) | (warm[1:] != warm[:-1])) + 1), n]
        if n and len(np.unique(ids)) != len(bounds) - 1:
            raise ValueError("the transitions of each episode must be contiguous")
        for a, b in itertools.pairwise(bounds if n else []):
            self._check_room(b - a, bool(warm[a]))
            ep_obs = np.vstack([obs[a:b], nxt[b - 1 : b]])
            episode = _Episode(ep_obs, data["actions"][a:b].copy(), int(ids[a]), int(steps[a]))
            self._append(episode, bool(warm[a]))
        self._next_id = next_id
        # rebuilding from the episodes must give the file back, row for row: this catches
        # unordered parts, skipped steps, broken continuity and overflowing capacities
        for key in _COLUMNS:
            if not np.array_equal(self._columns()[key], data[key]):
                raise ValueError(
                    f"{key} differs from what its episodes give: within an episode steps must "
                    "be consecutive and next_observations[i] == observations[i + 1], warm-up "
                    "rows must come first and each part fit its capacity"
                )
