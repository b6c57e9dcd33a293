"""One point of a sweep, as a worker process runs it: state of its directory, run, cost."""

from __future__ import annotations

import logging
import os
import resource
import shutil
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from symctl.sweep.spec import SweepPoint

__all__ = [
    "STATUSES",
    "PointConflictError",
    "PointResult",
    "conflict",
    "point_state",
    "run_point",
]

logger = logging.getLogger(__name__)

STATUSES = ("done", "skipped", "failed")

#: What training itself writes into a run directory before ``save_run`` (see symctl.runs).
_TRAINING_LOGS = ("progress", "events.", "checkpoint-")


@dataclass(frozen=True)
class PointResult:
    """What became of one point.

    Attributes
    ----------
    name : str
        The point's directory, relative to the sweep's.
    status : {"done", "skipped", "failed"}
    cpu_s : float or None
        User + system CPU seconds of the worker process (a fresh one per point: its start-up
        and imports included); None where not measured (a skipped point no earlier sweep
        recorded, a worker that died).
    peak_rss_mb : float or None
        Peak resident memory of the worker process, MiB.
    wall_s : float or None
        Wall time of the point's run in the worker.
    resumed : bool
        Training continued from a checkpoint of an interrupted run.
    error : dict or None
        ``{"type", "message", "traceback"}`` of a failed point.
    """

    name: str
    status: str
    cpu_s: float | None = None
    peak_rss_mb: float | None = None
    wall_s: float | None = None
    resumed: bool = False
    error: dict[str, str] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the ``points`` entries of ``sweep.json``)."""
        return asdict(self)

    @classmethod
    def failure(cls, name: str, err: BaseException) -> PointResult:
        """A failed point from an exception (one raised by or outside the worker)."""
        text = "".join(traceback.format_exception(err))
        return cls(
            name,
            "failed",
            error={"type": type(err).__name__, "message": str(err), "traceback": text[-4000:]},
        )


class PointConflictError(FileExistsError):
    """A point's directory holds a finished run of another config, seed or budget."""


def point_state(point: SweepPoint, directory: Path) -> str:
    """The state of a point's directory: ``absent``, ``unfinished``, ``finished`` or ``other``.

    A finished run reads back (:func:`symctl.runs.read_run`, which checks it against its
    manifest) and, for a pipeline point, has its report: ``report/index.html`` is the last
    file :func:`~symctl.pipeline.run.run_pipeline` writes. ``other`` is a finished run of
    another config, seed or ``fast`` flag (the spec or a preset changed): it is never removed.
    """
    from symctl.runs import RunFileError, read_run

    if not directory.exists():
        return "absent"
    try:
        info = read_run(directory)
    except RunFileError:
        return "unfinished"
    if (info.config, info.seed, info.fast) != (point.trained_config, point.seed, point.fast):
        return "other"
    if point.pipeline and not (directory / "report" / "index.html").is_file():
        return "unfinished"
    return "finished"


def conflict(point: SweepPoint, directory: Path) -> PointConflictError:
    """The error of a point whose directory holds another run."""
    return PointConflictError(
        f"{directory} holds a finished run of another config, seed or budget than the point "
        f"{point.name!r} (did the spec or the preset change?); move it away or sweep into "
        "another directory"
    )


def _resumable(point: SweepPoint, directory: Path) -> bool:
    """Whether an unfinished train-only point holds a checkpoint of its own run."""
    from symctl.rl.checkpoint import CheckpointError, latest_checkpoint

    if point.pipeline or not directory.is_dir():
        return False
    if any(not p.name.startswith(_TRAINING_LOGS) for p in directory.iterdir()):
        return False  # save_run had started: redo
    try:
        latest_checkpoint(directory, point.trained_config, point.seed, point.fast)
    except CheckpointError:
        return False
    return True


def _prepare(point: SweepPoint, directory: Path) -> bool:
    """Empty an unfinished point's directory, or keep it to resume; returns ``resume``."""
    if _resumable(point, directory):
        logger.info("%s: resuming an interrupted training run", point.name)
        return True
    if directory.exists():
        logger.info("%s: removing an unfinished run to redo it", point.name)
        shutil.rmtree(directory)
    return False


def _run(point: SweepPoint, directory: Path, resume: bool) -> None:
    from symctl.pipeline.run import run_pipeline
    from symctl.rl import train
    from symctl.rl.checkpoint import remove_checkpoints
    from symctl.runs import save_run

    if point.pipeline:
        say = logging.getLogger("symctl.pipeline").info
        run_pipeline(point.config, directory, point.seed, point.fast, say=say)
        return
    result = train(point.config, point.seed, point.fast, log_dir=directory, resume=resume)
    save_run(result, directory)
    remove_checkpoints(directory)


def _peak_rss_mb(usage: resource.struct_rusage) -> float:
    scale = 1 / 2**20 if sys.platform == "darwin" else 1 / 2**10  # bytes there, KiB on Linux
    return usage.ru_maxrss * scale


def run_point(point: SweepPoint, root: str | os.PathLike[str]) -> PointResult:
    """Run one point into ``root / point.name`` in this process; never raises for the run.

    Sets one torch thread (one point per core; the local engine starts its workers with
    ``OMP_NUM_THREADS=1``, Ray does so by default), clears or resumes an unfinished
    directory, runs the point and measures the process (``getrusage(RUSAGE_SELF)``): its
    CPU seconds and peak memory so far. The engines run each point in a fresh process, so
    these are the point's own, start-up and imports included.
    """
    import torch

    torch.set_num_threads(1)
    directory = Path(root) / point.name
    tic = time.perf_counter()
    resumed, error = False, None
    try:
        state = point_state(point, directory)
        if state == "other":
            raise conflict(point, directory)
        if state != "finished":  # finished: a retried task whose first attempt got there
            resumed = _prepare(point, directory)
            _run(point, directory, resumed)
    except Exception as err:  # recorded; the sweep goes on with the other points
        logger.warning("%s failed: %s: %s", point.name, type(err).__name__, err)
        error = PointResult.failure(point.name, err).error
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return PointResult(
        point.name,
        "failed" if error else "done",
        cpu_s=usage.ru_utime + usage.ru_stime,
        peak_rss_mb=_peak_rss_mb(usage),
        wall_s=time.perf_counter() - tic,
        resumed=resumed,
        error=error,
    )
