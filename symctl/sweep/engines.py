"""Running a sweep's points: a local process pool or Ray tasks, and ``sweep.json``."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from symctl.sweep.spec import SweepPoint, SweepSpec, points
from symctl.sweep.worker import PointResult, conflict, point_state, run_point

__all__ = ["ENGINES", "SWEEP_FILE", "Progress", "SweepResult", "run_sweep"]

logger = logging.getLogger(__name__)

ENGINES = ("local", "ray")
SWEEP_FILE = "sweep.json"
FORMAT, FORMAT_VERSION = "symctl-sweep", 1

#: Called after each point with its result, the points completed so far and their number.
Progress = Callable[[PointResult, int, int], None]


@dataclass(frozen=True)
class SweepResult:
    """A sweep's outcome: one :class:`PointResult` per point, in the spec's order."""

    directory: Path
    results: tuple[PointResult, ...]

    def count(self, status: str) -> int:
        """The number of points of a status (``done``, ``skipped`` or ``failed``)."""
        return sum(r.status == status for r in self.results)

    @property
    def failed(self) -> tuple[PointResult, ...]:
        """The failed points."""
        return tuple(r for r in self.results if r.status == "failed")


class _Record:
    """``out/sweep.json``: the spec and every point's status, rewritten after each point."""

    def __init__(self, out: Path, spec: SweepSpec, every: list[SweepPoint], engine: str) -> None:
        self.path = out / SWEEP_FILE
        self.earlier = self._earlier()  # a previous run's record: the costs of skipped points
        self.data: dict[str, Any] = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "spec": spec.to_dict(),
            "engine": engine,
            "started": _now(),
            "finished": None,
            "points": {},
        }
        for point in every:
            entry = {"preset": point.preset, "seed": point.seed, "params": dict(point.params)}
            entry.update(PointResult(point.name, "pending").to_dict())
            self.data["points"][point.name] = entry
        _atomic_write_json(self.path, self.data)  # "pending" until each point is through

    def _earlier(self) -> dict[str, Any]:
        try:
            return json.loads(self.path.read_text()).get("points", {})
        except (OSError, ValueError, AttributeError):
            return {}

    def skipped(self, name: str) -> PointResult:
        """A skipped point, with the cost an earlier sweep measured for it."""
        before = self.earlier.get(name, {})
        cost = {k: before.get(k) for k in ("cpu_s", "peak_rss_mb", "wall_s")}
        return PointResult(name, "skipped", resumed=bool(before.get("resumed")), **cost)

    def update(self, result: PointResult, final: bool = False) -> None:
        self.data["points"][result.name].update(result.to_dict())
        if final:
            self.data["finished"] = _now()
        _atomic_write_json(self.path, self.data)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _atomic_write_json(path: Path, data: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as handle:
        json.dump(data, handle, indent=2)
        handle.write("\n")
    os.replace(tmp, path)


@contextmanager
def _environ(**values: str) -> Iterator[None]:
    """Set environment variables for the processes started inside (restored after)."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _local(todo: list[SweepPoint], out: Path, max_parallel: int | None) -> Iterator[PointResult]:
    """Each point in a fresh spawned process, ``max_parallel`` at a time."""
    workers = max(1, min(max_parallel or os.cpu_count() or 1, len(todo)))
    context = multiprocessing.get_context("spawn")
    with (
        _environ(OMP_NUM_THREADS="1"),  # read by the workers' OpenMP as torch is imported
        ProcessPoolExecutor(workers, context, max_tasks_per_child=1) as pool,
    ):
        futures: dict[Future[PointResult], SweepPoint] = {
            pool.submit(run_point, point, str(out)): point for point in todo
        }
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as err:  # the worker died (killed, out of memory): a broken pool
                yield PointResult.failure(futures[future].name, err)


def _ray(
    todo: list[SweepPoint],
    out: Path,
    max_parallel: int | None,
    address: str | None,
    resources: Mapping[str, Any] | None,
) -> Iterator[PointResult]:
    """Each point as a Ray task (a fresh worker process each), ``max_parallel`` in flight.

    A local instance of its own is started (and shut down) unless one runs in this process
    or ``address`` names a cluster; without an address it never attaches to a cluster that
    ``ray start`` left on the machine (Ray's own default would, with that cluster's token).
    """
    try:
        import ray
    except ImportError:
        raise ImportError(
            "the ray engine needs Ray: pip install 'symctl[ray]' (or 'ray>=2.30,<3')"
        ) from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address)
        else:
            ray.init(address="local", num_cpus=max_parallel, include_dashboard=False)
    task = ray.remote(max_calls=1)(run_point).options(**{"num_cpus": 1, **(resources or {})})
    try:
        queue, pending = list(todo), dict[Any, SweepPoint]()
        limit = max_parallel or len(todo)
        while queue or pending:
            while queue and len(pending) < limit:
                point = queue.pop(0)
                pending[task.remote(point, str(out))] = point
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                point = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as err:  # the task's worker or node died
                    yield PointResult.failure(point.name, err)
    finally:
        if started:
            ray.shutdown()


def run_sweep(
    spec: SweepSpec,
    out: str | os.PathLike[str],
    engine: str = "local",
    address: str | None = None,
    max_parallel: int | None = None,
    resources: Mapping[str, Any] | None = None,
    progress: Progress | None = None,
) -> SweepResult:
    """Run every point of ``spec`` into its run directory under ``out``.

    A point whose directory holds its finished run is skipped (so an interrupted sweep is
    restarted by running it again); an unfinished one, from a crash, is resumed from its last
    training checkpoint (train-only points) or removed and redone. A failed point is recorded
    and the others go on. ``out/sweep.json`` holds the spec and each point's status
    (``done``, ``skipped`` or ``failed``, with the exception's type and message), its CPU
    seconds and peak memory; it is rewritten after each point.

    The local engine spawns its workers: a script calling this must guard its entry point
    with ``if __name__ == "__main__":`` (as :mod:`multiprocessing` requires).

    Parameters
    ----------
    spec : SweepSpec
    out : path
        The sweep directory (created if needed). With Ray on a cluster it must be on a file
        system every node mounts at the same path.
    engine : {"local", "ray"}
        ``local``: a process pool of ``max_parallel`` spawned workers (default: every core).
        ``ray``: one Ray task per point.
    address : str, optional
        Ray only: the cluster to connect to (``"HOST:PORT"`` of its head, ``"auto"``, or
        ``"ray://host:10001"`` through Ray Client, which needs ``ray[client]``); by default
        a Ray instance already initialised in this process, else a new local one.
    max_parallel : int, optional
        Points running at once (Ray: tasks in flight; by default as many as the cluster
        schedules).
    resources : dict, optional
        Ray only: options of each task (``ray.remote``'s: ``num_cpus``, ``memory``,
        ``num_gpus``, ``resources``, ``runtime_env``, ...); default ``{"num_cpus": 1}``.
    progress : callable, optional
        ``progress(result, completed, total)`` after each point, skipped ones included.

    Raises
    ------
    SweepSpecError, UnknownNameError, ConfigError
        If the spec does not resolve (before anything runs).
    ValueError
        For an unknown engine, ``max_parallel < 1``, or ``address``/``resources`` with the
        local engine.
    """
    if engine not in ENGINES:
        from symctl.errors import UnknownNameError

        raise UnknownNameError("sweep engine", engine, ENGINES)
    if max_parallel is not None and max_parallel < 1:
        raise ValueError(f"max_parallel must be >= 1, got {max_parallel}")
    if engine == "local" and (address is not None or resources is not None):
        raise ValueError("address and resources are options of the ray engine")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    every = points(spec)
    record = _Record(root, spec, every, engine)
    results: dict[str, PointResult] = {}
    todo = []

    def finish(result: PointResult) -> None:
        results[result.name] = result
        record.update(result, final=len(results) == len(every))
        if progress is not None:
            progress(result, len(results), len(every))

    for point in every:
        state = point_state(point, root / point.name)
        if state == "finished":
            finish(record.skipped(point.name))
        elif state == "other":
            finish(PointResult.failure(point.name, conflict(point, root / point.name)))
        else:
            todo.append(point)
    tic = time.perf_counter()
    if todo:
        logger.info("sweep: %d of %d points to run on %s", len(todo), len(every), engine)
        run = (
            _local(todo, root, max_parallel)
            if engine == "local"
            else _ray(todo, root, max_parallel, address, resources)
        )
        for result in run:
            finish(result)
    logger.info("sweep: finished in %.1f s", time.perf_counter() - tic)
    return SweepResult(root, tuple(results[p.name] for p in every))
