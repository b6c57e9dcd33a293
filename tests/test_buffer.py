"""Contracts of the transition buffer: order, FIFO, episode boundaries, splits, files, bad input."""

from __future__ import annotations

import doctest
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import symctl.data.buffer as buffer_module
from symctl.data import BufferFileError, TransitionBuffer, TransitionDataError, WarmupFullError

N_OBS, N_ACT = 3, 2


def episode(episode_tag: float, length: int, n_obs: int = N_OBS, n_act: int = N_ACT):
    """An episode whose values encode (tag, step), so every row is distinct and traceable."""
    steps = np.arange(length + 1, dtype=float)
    obs = episode_tag * 1000.0 + steps[:, None] + np.arange(n_obs) / 10.0
    act = -(episode_tag * 1000.0 + steps[:-1, None] + np.arange(n_act) / 10.0)
    return obs, act


def filled(capacity: int = 2400, warmup_capacity: int | None = None) -> TransitionBuffer:
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=capacity, warmup_capacity=warmup_capacity)
    buf.add_episode(*episode(1, 4), warmup=True)
    buf.add_episode(*episode(2, 5))
    buf.add_episode(*episode(3, 3), warmup=True)
    buf.add_episode(*episode(4, 6))
    return buf


def test_docstring_example_runs():
    failures, tried = doctest.testmod(buffer_module, extraglobs={"np": np})
    assert tried > 0 and failures == 0


def test_add_len_and_order_warmup_first_then_onpolicy_oldest_first():
    buf = filled()
    assert len(buf) == 18 and (buf.n_warmup, buf.n_onpolicy) == (7, 11)
    assert buf.episode_ids.tolist() == [0] * 4 + [2] * 3 + [1] * 5 + [3] * 6
    assert buf.steps.tolist() == [*range(4), *range(3), *range(5), *range(6)]
    assert buf.is_warmup.tolist() == [True] * 7 + [False] * 11
    obs, act = episode(2, 5)
    np.testing.assert_array_equal(buf.observations[7:12], obs[:-1])
    np.testing.assert_array_equal(buf.next_observations[7:12], obs[1:])
    np.testing.assert_array_equal(buf.actions[7:12], act)
    assert buf.observations.dtype == np.float64 and buf.observations.shape == (18, N_OBS)
    assert buf.actions.shape == (18, N_ACT)
    assert buf.episode_ids.dtype == np.int64 and buf.steps.dtype == np.int64
    assert buf.is_warmup.dtype == np.bool_
    assert (buf.n_obs, buf.n_actions, buf.capacity, buf.warmup_capacity) == (3, 2, 2400, None)


def test_columns_are_cached_read_only_and_the_input_is_copied():
    buf = TransitionBuffer(N_OBS, N_ACT)
    obs, act = episode(1, 3)
    buf.add_episode(obs, act)
    assert buf.observations is buf.observations  # no copy per access
    with pytest.raises(ValueError, match="read-only"):
        buf.observations[0, 0] = 5.0
    obs[0, 0] = 99.0
    act[0, 0] = 99.0
    assert buf.observations[0, 0] == 1000.0 and buf.actions[0, 0] == -1000.0
    before = buf.observations
    buf.add_episode(*episode(2, 2))
    assert len(buf.observations) == 5 and len(before) == 3


def test_fifo_drops_the_oldest_onpolicy_transitions_one_at_a_time_and_never_warmup():
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=5)
    buf.add_episode(*episode(1, 2), warmup=True)
    for tag in (2, 3, 4):
        buf.add_episode(*episode(tag, 3))
    # 9 on-policy transitions, 5 kept: the last 2 of episode 2 and all 3 of episode 3
    assert buf.n_onpolicy == 5 and buf.n_warmup == 2
    assert buf.episode_ids.tolist() == [0, 0, 2, 2, 3, 3, 3]
    assert buf.steps.tolist() == [0, 1, 1, 2, 0, 1, 2]
    np.testing.assert_array_equal(buf.observations[2], episode(3, 3)[0][1])
    buf.add_episode(*episode(5, 20))  # longer than the capacity: only its last 5 steps stay
    assert buf.episode_ids.tolist() == [0, 0, 4, 4, 4, 4, 4]
    assert buf.steps.tolist() == [0, 1, 15, 16, 17, 18, 19]
    np.testing.assert_array_equal(buf.next_observations[-1], episode(5, 20)[0][-1])


def test_zero_capacity_keeps_only_warmup_data_but_still_issues_ids():
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=0)
    assert buf.add_episode(*episode(1, 3)) == 0
    assert buf.add_episode(*episode(2, 3), warmup=True) == 1
    assert len(buf) == 3 and buf.is_warmup.all()


def test_warmup_capacity_is_enforced_without_changing_the_buffer():
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=4, warmup_capacity=5)
    buf.add_episode(*episode(1, 3), warmup=True)
    with pytest.raises(WarmupFullError, match="room for 2 of its 5 transitions, got 3"):
        buf.add_episode(*episode(2, 3), warmup=True)
    assert len(buf) == 3 and buf.add_episode(*episode(3, 2), warmup=True) == 1
    assert buf.n_warmup == 5
    buf.add_episode(*episode(4, 3))  # on-policy data are not limited by warmup_capacity
    assert buf.n_onpolicy == 3


def brute_force_runs(buf: TransitionBuffer, horizon: int, allowed=None) -> list[list[int]]:
    n = len(buf)
    allowed = set(range(n)) if allowed is None else set(allowed)
    runs = []
    for s in range(n - horizon + 1):
        run = list(range(s, s + horizon))
        same = all(buf.episode_ids[i] == buf.episode_ids[s] for i in run)
        consecutive = all(buf.steps[i] == buf.steps[s] + (i - s) for i in run)
        if same and consecutive and set(run) <= allowed:
            runs.append(run)
    return runs


@settings(max_examples=60, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 7), min_size=1, max_size=12),
    warm=st.lists(st.booleans(), min_size=12, max_size=12),
    capacity=st.integers(0, 25),
    horizon=st.integers(1, 5),
    data=st.data(),
)
def test_no_transition_crosses_an_episode_boundary(lengths, warm, capacity, horizon, data):
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=capacity)
    onpolicy_stream = []
    for i, length in enumerate(lengths):
        obs, act = episode(i + 1, length)
        assert buf.add_episode(obs, act, warmup=warm[i]) == i
        if not warm[i]:
            onpolicy_stream += [(i, t) for t in range(length)]
    kept = list(zip(buf.episode_ids.tolist(), buf.steps.tolist(), strict=True))
    n_warm = sum(length for length, w in zip(lengths, warm, strict=False) if w)
    assert buf.n_warmup == n_warm
    assert (
        kept[n_warm:]
        == onpolicy_stream[len(onpolicy_stream) - min(capacity, len(onpolicy_stream)) :]
    )
    # o' of row i is o of row i + 1 exactly when row i + 1 continues row i's episode
    ids, steps = buf.episode_ids, buf.steps
    for i in range(len(buf) - 1):
        continues = ids[i + 1] == ids[i] and steps[i + 1] == steps[i] + 1
        equal = np.array_equal(buf.next_observations[i], buf.observations[i + 1])
        assert equal == continues
    # and every stored transition is the one its episode had at that step
    for i, (e, t) in enumerate(kept):
        obs, act = episode(e + 1, lengths[e])
        assert np.array_equal(buf.observations[i], obs[t])
        assert np.array_equal(buf.next_observations[i], obs[t + 1])
        assert np.array_equal(buf.actions[i], act[t])
    runs = buf.sequences(horizon)
    assert runs.dtype == np.int64 and runs.shape[1] == horizon
    assert runs.tolist() == brute_force_runs(buf, horizon)
    allowed = data.draw(st.lists(st.integers(0, max(len(buf) - 1, 0)), unique=True))
    allowed = [i for i in allowed if i < len(buf)]
    restricted = buf.sequences(horizon, indices=np.array(allowed, dtype=np.int64))
    assert restricted.tolist() == brute_force_runs(buf, horizon, allowed)


def test_sequences_of_a_small_buffer():
    buf = TransitionBuffer(N_OBS, N_ACT, capacity=4)
    buf.add_episode(*episode(1, 3))
    buf.add_episode(*episode(2, 2))  # drops the first step of episode 0
    assert buf.sequences(2).tolist() == [[0, 1], [2, 3]]
    assert buf.sequences(3).shape == (0, 3)
    assert buf.sequences(1, indices=[3, 1]).tolist() == [[1], [3]]
    assert buf.sequences(2, indices=[0, 2, 3]).tolist() == [[2, 3]]
    assert TransitionBuffer(1, 1).sequences(2).shape == (0, 2)
    with pytest.raises(ValueError, match="horizon must be an integer >= 1, got 0"):
        buf.sequences(0)
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 4\), got 0..4"):
        buf.sequences(1, indices=[0, 4])


def test_split_is_seeded_disjoint_complete_and_respects_the_fraction():
    buf = TransitionBuffer(N_OBS, N_ACT)
    for tag in range(10):
        buf.add_episode(*episode(tag, 10))
    train, val = buf.split(0.2, seed=3)
    again = buf.split(0.2, seed=3)
    np.testing.assert_array_equal(train, again[0])
    np.testing.assert_array_equal(val, again[1])
    assert len(val) == 20 and len(train) == 80
    assert np.intersect1d(train, val).size == 0
    np.testing.assert_array_equal(np.sort(np.concatenate([train, val])), np.arange(100))
    assert not np.array_equal(val, buf.split(0.2, seed=4)[1])
    assert len(buf.split(0.125)[1]) == 13  # 12.5 rounds half up
    assert len(buf.split(0.001)[1]) == 1 and len(buf.split(0.999)[0]) == 1  # never empty
    expected = np.sort(np.random.default_rng(3).permutation(100)[:20])
    np.testing.assert_array_equal(val, expected)


def test_split_rejects_bad_fractions_and_tiny_buffers():
    buf = TransitionBuffer(N_OBS, N_ACT)
    buf.add_episode(*episode(1, 1))
    with pytest.raises(ValueError, match="at least 2 transitions, the buffer holds 1"):
        buf.split()
    buf.add_episode(*episode(2, 1))
    assert [len(part) for part in buf.split(0.5)] == [1, 1]
    for fraction in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match=r"val_fraction must lie in \(0, 1\)"):
            buf.split(fraction)
    with pytest.raises(ValueError, match="at least 2 episodes, the buffer holds 1"):
        _one_episode().split_episodes()


def _one_episode() -> TransitionBuffer:
    buf = TransitionBuffer(N_OBS, N_ACT)
    buf.add_episode(*episode(1, 5))
    return buf


def test_split_episodes_keeps_episodes_whole():
    buf = filled()
    for tag in range(5, 11):
        buf.add_episode(*episode(tag, 2))
    train, val = buf.split_episodes(0.3, seed=1)
    ids = buf.episode_ids
    assert len(np.unique(ids[val])) == 3  # round(0.3 * 10)
    assert np.intersect1d(ids[train], ids[val]).size == 0
    np.testing.assert_array_equal(np.sort(np.concatenate([train, val])), np.arange(len(buf)))
    again = buf.split_episodes(0.3, seed=1)
    np.testing.assert_array_equal(val, again[1])
    splits = {tuple(np.unique(ids[buf.split_episodes(0.3, seed=s)[1]])) for s in range(10)}
    assert len(splits) > 1
    for run in buf.sequences(2, indices=val):  # validation rollouts stay inside validation
        assert set(run) <= set(val.tolist())


def test_sample_is_reproducible_with_an_explicit_generator():
    buf = filled()
    a = buf.sample(10, np.random.default_rng(7))
    b = buf.sample(10, np.random.default_rng(7))
    assert a.keys() == b.keys() == {"indices", *buffer_module._COLUMNS}
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(a["observations"], buf.observations[a["indices"]])
    np.testing.assert_array_equal(a["steps"], buf.steps[a["indices"]])
    assert len(np.unique(a["indices"])) == 10  # without replacement while the pool suffices
    c = buf.sample(10, np.random.default_rng(8))
    assert not np.array_equal(a["indices"], c["indices"])
    pool = np.array([1, 4, 9])
    d = buf.sample(3, np.random.default_rng(0), indices=pool)
    assert sorted(d["indices"].tolist()) == [1, 4, 9]
    e = buf.sample(50, np.random.default_rng(0), indices=pool)  # larger: with replacement
    assert e["indices"].shape == (50,) and set(e["indices"].tolist()) <= {1, 4, 9}


def test_sample_rejects_bad_arguments():
    buf = filled()
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        buf.sample(4, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1, got 0"):
        buf.sample(0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="empty"):
        TransitionBuffer(1, 1).sample(1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="1-d integer array"):
        buf.sample(1, np.random.default_rng(0), indices=np.array([0.5]))


def assert_same(a: TransitionBuffer, b: TransitionBuffer) -> None:
    assert (a.n_obs, a.n_actions, a.capacity, a.warmup_capacity) == (
        b.n_obs,
        b.n_actions,
        b.capacity,
        b.warmup_capacity,
    )
    assert (a.n_warmup, a.n_onpolicy) == (b.n_warmup, b.n_onpolicy)
    for key in buffer_module._COLUMNS:
        x, y = getattr(a, key), getattr(b, key)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), key


@pytest.mark.parametrize("warmup_capacity", [None, 9])
def test_save_load_round_trip_is_bitwise(tmp_path, warmup_capacity):
    buf = filled(capacity=8, warmup_capacity=warmup_capacity)
    obs, act = episode(0.123456789, 4)
    buf.add_episode(obs * np.pi, act / 3.0)  # values that need all 64 bits
    path = tmp_path / "buffer"  # no extension: the file is written at exactly this path
    buf.save(path)
    assert path.exists()
    loaded = TransitionBuffer.load(path)
    assert_same(buf, loaded)
    assert loaded.add_episode(*episode(9, 2)) == buf.add_episode(*episode(9, 2)) == 5
    assert_same(buf, loaded)  # and the FIFO keeps working the same way
    with np.load(path, allow_pickle=False) as npz:  # a plain file, no pickled objects
        assert all(npz[k].dtype != object for k in npz.files)
    empty = TransitionBuffer(2, 1, capacity=3)
    empty.save(tmp_path / "empty.npz")
    assert_same(empty, TransitionBuffer.load(tmp_path / "empty.npz"))


def tamper(tmp_path, **changes):
    buf = filled(capacity=9)
    buf.save(tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz") as npz:
        data = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    path = tmp_path / "tampered.npz"
    np.savez(path, **data)
    return path, buf


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda b: {"steps": None}, r"misses \['steps'\]"),
        (lambda b: {"extra": np.zeros(1)}, r"adds \['extra'\]"),
        (lambda b: {"format_version": np.int64(2)}, "format version 1 expected, got 2"),
        (lambda b: {"n_obs": np.int32(3)}, "n_obs must be an int64 scalar"),
        (lambda b: {"observations": b.observations[:, :2]}, r"observations must be float64"),
        (lambda b: {"actions": b.actions.astype(np.float32)}, "actions must be float64"),
        (lambda b: {"is_warmup": b.is_warmup[:-1]}, "is_warmup must be bool"),
        (lambda b: {"n_actions": np.int64(0)}, "n_actions must be an integer >= 1"),
        (lambda b: {"observations": _with(b.observations, (2, 1), np.nan)}, r"index \(2, 1\)"),
        (lambda b: {"next_observations": _with(b.next_observations, (0, 0), 7.0)}, "differs"),
        (lambda b: {"steps": _with(b.steps, 1, 5)}, "steps differs"),
        (lambda b: {"is_warmup": ~b.is_warmup}, "observations differs"),
        (lambda b: {"episode_ids": _with(b.episode_ids, 0, 3)}, "contiguous"),
        (lambda b: {"episode_ids": b.episode_ids + 10}, r"lie in \[0, 4\)"),
        (lambda b: {"capacity": np.int64(5)}, "differs"),
        (lambda b: {"warmup_capacity": np.int64(6)}, "room for"),
    ],
)
def test_a_tampered_file_is_rejected(tmp_path, change, message):
    path, buf = tamper(tmp_path, **change(filled(capacity=9)))
    with pytest.raises(BufferFileError, match=message):
        TransitionBuffer.load(path)


def _with(array, index, value):
    out = array.copy()
    out[index] = value
    return out


class _Payload:
    """Unpickling this would create a directory: the loader must never get that far."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def test_an_object_array_is_rejected_without_unpickling(tmp_path):
    marker = str(tmp_path / "unpickled")
    bad = np.empty(1, dtype=object)
    bad[0] = _Payload(marker)
    path, _ = tamper(tmp_path, steps=bad)
    with pytest.raises(BufferFileError, match="is not a saved buffer"):
        TransitionBuffer.load(path)
    assert not os.path.exists(marker)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(BufferFileError):
        TransitionBuffer.load(tmp_path / "junk.npz")


@pytest.mark.parametrize(
    ("obs", "act", "error", "message"),
    [
        (
            np.zeros((4, 2)),
            np.zeros((3, N_ACT)),
            TransitionDataError,
            r"observations must have shape \(n, 3\), got \(4, 2\)",
        ),
        (
            np.zeros((4, N_OBS)),
            np.zeros((3, 1)),
            TransitionDataError,
            r"actions must have shape \(n, 2\), got \(3, 1\)",
        ),
        (
            np.zeros(4),
            np.zeros((3, N_ACT)),
            TransitionDataError,
            r"observations must have shape .*got \(4,\)",
        ),
        (
            _with(np.zeros((4, N_OBS)), (2, 1), np.nan),
            np.zeros((3, N_ACT)),
            TransitionDataError,
            r"observations must be finite, got nan at index \(2, 1\)",
        ),
        (
            np.zeros((4, N_OBS)),
            _with(np.zeros((3, N_ACT)), (1, 0), -np.inf),
            TransitionDataError,
            r"actions must be finite, got -inf at index \(1, 0\)",
        ),
        (
            np.zeros((1, N_OBS)),
            np.zeros((0, N_ACT)),
            TransitionDataError,
            "T >= 1 actions .* got 0 actions",
        ),
        (
            np.zeros((3, N_OBS)),
            np.zeros((3, N_ACT)),
            TransitionDataError,
            "got 3 actions and 3 observations",
        ),
        (
            [["a", "b", "c"]],
            np.zeros((0, N_ACT)),
            TransitionDataError,
            "observations must be a numeric array",
        ),
    ],
)
def test_bad_episodes_are_rejected_and_leave_the_buffer_unchanged(obs, act, error, message):
    buf = filled()
    with pytest.raises(error, match=message):
        buf.add_episode(obs, act)
    assert len(buf) == 18 and buf.add_episode(*episode(5, 1)) == 4  # no id was used up
    assert issubclass(error, ValueError)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_obs": 0, "n_actions": 1}, "n_obs must be an integer >= 1, got 0"),
        ({"n_obs": 2, "n_actions": 1.0}, "n_actions must be an integer >= 1, got 1.0"),
        ({"n_obs": 2, "n_actions": 1, "capacity": -1}, "capacity must be an integer >= 0"),
        ({"n_obs": 2, "n_actions": 1, "warmup_capacity": True}, "warmup_capacity must be"),
    ],
)
def test_bad_settings_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TransitionBuffer(**kwargs)
