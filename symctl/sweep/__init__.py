"""Sweeps: presets x training seeds x k_dyn x latent sizes x thresholds, locally or on Ray.

A sweep is a :class:`SweepSpec` (in TOML, :func:`load_spec`); :func:`points` expands it into
:class:`SweepPoint` s, each an ordinary run directory under the sweep's, named by the values
it varies (``burgers-fo-k5-paper/k10-t0.01/seed-2``; a dimension of one value is set but not
named). :func:`run_sweep` runs them; :func:`aggregate` and :func:`write_aggregate` tabulate
mean ± std over the seeds::

    spec = load_spec("sweep.toml")          # presets = ["burgers-fo-k5-paper"], seeds = [0, 1, 2]
    result = run_sweep(spec, "runs/sweep")  # every core; skips finished points
    write_aggregate("runs/sweep")           # aggregate.json, aggregate.md, sample-efficiency.png

Restarts and failures: a point whose directory holds its finished run is skipped, an
unfinished one (a crash) resumes from its last training checkpoint (train-only points) or is
removed and redone, a failed one is recorded in ``sweep.json`` (the exception's type and
message) without stopping the others, and is retried by the next run of the sweep. A
directory holding a finished run of another config (the spec or a preset changed) is never
removed: that point fails and says so.

Engines. ``local`` runs a process pool over the machine's cores (``max_parallel`` workers,
``spawn``ed, a fresh process per point, one OpenMP and torch thread each). ``ray`` submits
each point as a Ray task (``pip install 'symctl[ray]'``; Ray is imported only then). Without
``address`` it uses the Ray instance this process has initialised, else starts a local one
(and shuts down only that one). On a cluster::

    ray start --head --port=6379                 # on the head node
    ray start --address=HEAD:6379                # on every other node
    symctl sweep sweep.toml --out /shared/sweep --engine ray --address auto      # on a node
    symctl sweep sweep.toml --out /shared/sweep --engine ray --address HEAD:6379
                                                 # the head by its address, as ray start says
    symctl sweep sweep.toml --out /shared/sweep --engine ray --address ray://HEAD:10001
                                 # Ray Client, from a machine outside the cluster: needs
                                 # pip install 'ray[client]' (symctl's extras install plain ray)

Ray authenticates its clients by a token (``RAY_AUTH_MODE=token``, the default of the
pinned Ray for clusters started by hand): create one with ``ray get-auth-token --generate``
(or set ``RAY_AUTH_TOKEN``) and make it known on every node and to the driver before
``ray start``. Every node needs the same symctl installed (or
``resources={"runtime_env": {...}}``, any of ``ray.remote``'s options: ``num_cpus``
(default 1), ``memory``, ``num_gpus``, ...), and the ``--out`` directory on a file system
all nodes mount at the same path (NFS, a cluster's scratch space): the workers write the
run directories, the driver reads them and writes ``sweep.json``. With ``ray://`` the
driver is the machine running ``symctl sweep``, which must see that path too.

What one point costs (its worker process: CPU seconds, start-up and imports included, and
peak RSS; one thread; measured on a shared 2-core x86-64 machine, torch 2.13 CPU; each
sweep records these per point in ``sweep.json``), to size a sweep or a task's ``memory``::

    point                                    CPU s    peak RSS   wall
    burgers-fo-k5-paper, train only          72       372 MiB    87 s
    burgers-fo-k5-paper, whole pipeline      89       553 MiB    93 s
    burgers-fo-k5-paper --fast, train only    3.5     342 MiB     2.5 s
    burgers-fo-k5-paper --fast, pipeline     15       484 MiB    21 s
    burgers-po-k5-paper --fast, train only    3.5     338 MiB     2.4 s

A spawned worker adds about 2 s of wall time before its point starts, a Ray worker about
as much, and a local Ray instance about 4 s to start.
"""

from symctl.sweep.aggregate import (
    RESULT_COLUMNS,
    aggregate,
    format_stat,
    markdown_tables,
    plot_sample_efficiency,
    result_cells,
    window_stats,
    write_aggregate,
)
from symctl.sweep.engines import ENGINES, SWEEP_FILE, SweepResult, run_sweep
from symctl.sweep.spec import (
    GRIDS,
    SweepPoint,
    SweepSpec,
    SweepSpecError,
    SweepSpecTypeError,
    load_spec,
    points,
)
from symctl.sweep.worker import PointConflictError, PointResult, run_point

__all__ = [
    "ENGINES",
    "GRIDS",
    "RESULT_COLUMNS",
    "SWEEP_FILE",
    "PointConflictError",
    "PointResult",
    "SweepPoint",
    "SweepResult",
    "SweepSpec",
    "SweepSpecError",
    "SweepSpecTypeError",
    "aggregate",
    "format_stat",
    "load_spec",
    "markdown_tables",
    "plot_sample_efficiency",
    "points",
    "result_cells",
    "run_point",
    "run_sweep",
    "window_stats",
    "write_aggregate",
]
