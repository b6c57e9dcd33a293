"""Command line of symctl (``symctl --help``): each command one stage of the library."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from symctl import __version__
from symctl.artifacts import atomic_write_text
from symctl.controllers import BASELINES, make_baseline
from symctl.errors import UnknownNameError
from symctl.evaluation import (
    CASES,
    PROTOCOLS,
    SEED_SETS,
    SEEDS,
    EvaluationResult,
    evaluate,
    evaluation_task,
)

__all__ = ["format_benchmark", "format_table", "main"]

DESCRIPTION = """\
Interpretable, data-efficient control of PDEs (Burgers 1D, the Navier-Stokes cavity).

symctl trains PPO Dyna-style on a learned sparse latent model of the PDE (autoencoders and
SINDy-C), prints that model's equations, analyses its equilibria and stability, and races the
latent NMPC, the linear MPC, LQR, PPO and the classical controllers on the real PDE.

  symctl presets                              the training presets
  symctl run burgers-fo-nu001-k5 --out DIR    train, equations, analysis, benchmark, report
  symctl baselines                            the classical controllers on every case"""

CONTROLLERS = ("zero", "p", "constant", "open-loop", "reference-lid")
FORMATS = ("latex", "text", "markdown", "json")  # symctl.pipeline.equations.FORMATS
BENCHMARK_CONTROLLERS = (  # symctl.pipeline.control.CONTROLLERS
    "ppo",
    "nmpc",
    "lmpc",
    "lqr",
    "zero",
    "p",
    "constant",
    "open-loop",
    "reference-lid",
    "baseline-ppo",
)


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--seeds takes integers like 42,123, got {text!r}"
        ) from None
    if not seeds:
        raise argparse.ArgumentTypeError("--seeds needs at least one seed")
    if min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {text!r}")
    return seeds


def _seeds_or_set(text: str) -> tuple[int, ...] | str:
    """``--seeds`` of the evaluation commands: integers, or a named set (dev, test)."""
    return text if text in SEED_SETS else _seeds(text)


def _integer(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


def _number(low: float | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number (>= ``low`` if given)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or (low is not None and value < low):
            bound = "" if low is None else f" >= {low:g}"
            raise argparse.ArgumentTypeError(f"must be a finite number{bound}, got {text!r}")
        return value

    return parse


def _output_file(text: str) -> Path:
    """An argparse type: a file to write, in an existing directory (checked before the work)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name")
    if not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"directory {str(path.parent)!r} does not exist")
    return path


def _output_directory(text: str) -> Path:
    """An argparse type: a run directory to write (new, or an existing directory)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    return path


def format_table(results: Sequence[EvaluationResult], markdown: bool = False) -> str:
    """Results as a table: one row per case, controller and window."""
    head = ["env", "controller", "protocol", "window", "per-step reward", "episode sum", "diverged"]
    rows = [
        [
            r.env,
            r.controller,
            r.protocol,
            name,
            f"{w.per_step_mean:.4g} ± {w.per_step_std:.2g}",
            f"{w.sum_mean:.5g} ± {w.sum_std:.3g}",
            f"{r.diverged}/{len(r.seeds)}",
        ]
        for r in results
        for name, w in r.windows.items()
    ]
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=False)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join(
        [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
        + [fmt.format(*row) for row in rows]
    )


def _evaluate_one(env: str, controller: str, args: argparse.Namespace) -> EvaluationResult:
    task = evaluation_task(env)
    policy = make_baseline(controller, task, gain=args.gain)
    return evaluate(policy, env, args.seeds, args.protocol, controller, task=task)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    if (args.policy is None) == (args.controller is None):
        raise ValueError("give one of --controller (a classical baseline) and --policy DIR")
    if args.policy is not None:
        from symctl.runs import load_run

        run = load_run(args.policy)
        env = args.env or run.config.eval_case
        replace(run.config, eval_case=env)  # a ConfigError if the policy cannot act on env
        overrides = {k: v for k, v in run.config.env_overrides.items() if k != "episode_steps"}
        task = evaluation_task(env, **overrides)
        result = evaluate(
            run.controller, env, args.seeds, args.protocol, f"ppo:{run.config.name}", task=task
        )
    else:
        if args.env is None:
            raise ValueError("--controller needs --env")
        result = _evaluate_one(args.env, args.controller, args)
    print(format_table([result]))
    if args.json:
        result.save_json(args.json)
    return 0


def _cmd_baselines(args: argparse.Namespace) -> int:
    results = []
    for env in CASES:
        if args.protocol == "paper" and CASES[env].paper_windows is None:
            continue
        for controller in BASELINES["ns" if env == "ns" else "burgers"]:
            tic = time.perf_counter()
            results.append(_evaluate_one(env, controller, args))
            print(
                f"  {env:16s} {controller:10s} {time.perf_counter() - tic:6.1f} s", file=sys.stderr
            )
    print(format_table(results))
    if args.markdown:
        command = "symctl baselines" + (" --protocol paper" if args.protocol == "paper" else "")
        if isinstance(args.seeds, str):
            command += "" if args.seeds == "dev" else f" --seeds {args.seeds}"
        elif tuple(args.seeds) != SEEDS:
            command += " --seeds " + ",".join(map(str, args.seeds))
        text = (
            f"<!-- generated by `{command} --markdown {args.markdown}` -->\n\n"
            f"{format_table(results, markdown=True)}\n"
        )
        Path(args.markdown).write_text(text)
    if args.json:
        Path(args.json).write_text(json.dumps([r.to_dict() for r in results], indent=2) + "\n")
    return 0


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    from symctl.pipeline.leaderboard import (
        headline_table,
        read_leaderboard,
        render_leaderboard,
        run_leaderboard,
        with_headline,
        write_leaderboard,
    )
    from symctl.results import provenance

    if args.source is not None:
        evaluates = (args.runs, args.cases, args.members, args.out, args.oracle, args.peer_ranks)
        if any(evaluates) or args.jobs != 1 or args.no_peer:
            raise ValueError("--from re-renders a leaderboard: it takes only --readme")
        data = read_leaderboard(args.source)
        print(f"wrote {render_leaderboard(args.source)}", file=sys.stderr)
    else:
        if args.out is None:
            raise ValueError("the leaderboard needs --out DIR (or --from FILE to re-render one)")
        cases = None if args.cases is None else [c for text in args.cases for c in text.split(",")]
        if args.no_peer and args.peer_ranks:
            raise ValueError("--no-peer and --peer-ranks contradict each other")
        from symctl.control.dmdc import RANKS

        origin = provenance(["symctl", *args.argv])  # the code that runs, before it runs
        data = run_leaderboard(
            args.runs or (),
            cases,
            args.members,
            say=lambda line: print(line, file=sys.stderr),
            jobs=args.jobs,
            oracle=args.oracle,
            peer_ranks=() if args.no_peer else args.peer_ranks or RANKS,
        )
        path = write_leaderboard(data, args.out, origin=origin)
        data = read_leaderboard(path)
        print(f"wrote {path} and {path.with_suffix('.md')}", file=sys.stderr)
    if args.readme is not None:
        atomic_write_text(args.readme, with_headline(args.readme.read_text(), data))
        print(f"updated the headline table of {args.readme}", file=sys.stderr)
    print(headline_table(data), end="")
    return 0


def _progress_line(budget: int) -> Callable[[dict[str, Any]], None]:
    """A one-line progress display on stderr: real interactions and the latest evaluation."""

    def show(event: dict[str, Any]) -> None:
        done = event["fom_interactions"]
        bar = "#" * int(30 * min(done / max(budget, 1), 1.0))
        windows = event["windows"]
        scores = "  ".join(f"{w} {v['per_step_mean']:.4g}" for w, v in windows.items())
        loss = event.get("surrogate_loss")
        extra = f"  surrogate loss {loss:.4g}" if loss is not None else ""
        print(
            f"\r[{bar:<30}] {done}/{budget} real steps  {scores}{extra}",
            end="",
            file=sys.stderr,
            flush=True,
        )

    return show


def _cmd_train(args: argparse.Namespace) -> int:
    from symctl.config import load_config
    from symctl.rl import train
    from symctl.rl.checkpoint import remove_checkpoints
    from symctl.runs import save_run

    config = load_config(args.config)
    if args.resume:
        if not args.out.is_dir():
            raise ValueError(f"--resume needs the interrupted run's directory; {args.out} is none")
    elif args.out.exists() and any(args.out.iterdir()):
        raise ValueError(
            f"{args.out} is not empty; a run directory is never overwritten (to continue an "
            "interrupted run, add --resume)"
        )
    budget = (config.fast() if args.fast else config).real_step_budget
    result = train(
        config,
        seed=args.seed,
        fast=args.fast,
        log_dir=args.out,
        progress=_progress_line(budget),
        resume=args.resume,
    )
    print(file=sys.stderr)
    save_run(result, args.out)
    remove_checkpoints(args.out)  # the run is saved: its checkpoints are no longer needed
    print(
        f"{config.name}: {result.fom_interactions} real steps in {result.wall_time_s:.1f} s; "
        f"run written to {args.out}"
    )
    for window, stats in result.final["windows"].items():
        mean, std = stats["per_step_mean"], stats["per_step_std"]
        print(f"  {window}: per-step reward {mean:.4g} ± {std:.2g}")
    return 0


def _cmd_equations(args: argparse.Namespace) -> int:
    from symctl.pipeline.equations import export_equations

    result = export_equations(
        args.directory, args.threshold, args.display_only, args.precision, args.c_code, args.model
    )
    print(result.render(args.format))
    written = ", ".join(str(f.relative_to(args.directory)) for f in result.files)
    print(f"wrote {written} in {args.directory}", file=sys.stderr)
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from symctl.pipeline.control import analyze_run

    data = analyze_run(args.directory, n_starts=args.starts, seed=args.seed)
    for e in data["equilibria"]:
        print(
            f"equilibrium z = {_vector(e['z'])}: spectral radius {e['spectral_radius']:.4g} "
            f"({'stable' if e['stable'] else 'unstable'}), ctrb rank {e['ctrb_rank']}, "
            f"obsv rank {e['obsv_rank']}, closed-loop radius "
            f"{_maybe(e['closed_loop_spectral_radius'])}"
        )
    if not data["equilibria"]:
        fb = data["fallback"]
        print(f"no equilibrium: {fb['reason']} (residual {fb['residual']:.3g})")
    loop = data["ppo_closed_loop"]
    what = "PPO and filter closed loop" if loop.get("with_observer") else "PPO closed loop"
    print(f"{what} at the linearisation point: spectral radius {loop['spectral_radius']:.4g}")
    print(f"wrote analysis.json in {args.directory}", file=sys.stderr)
    return 0


def _vector(values: Sequence[float | None]) -> str:
    return "[" + ", ".join(_maybe(v) for v in values) + "]"


def _maybe(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _cmd_benchmark(args: argparse.Namespace) -> int:
    from symctl.pipeline.control import benchmark_run

    controllers = [c for c in args.controllers.split(",") if c] if args.controllers else None
    data = benchmark_run(
        args.directory, controllers, args.seeds, args.horizon, args.baseline, args.protocol
    )
    print(format_benchmark(data))
    print(f"wrote benchmark.json and benchmark.csv in {args.directory}", file=sys.stderr)
    return 0


def format_benchmark(data: dict[str, Any]) -> str:
    """The benchmark as a table: one row per controller, case and window."""
    from symctl.pipeline.control import BENCHMARK_HEAD, benchmark_rows

    head, rows = BENCHMARK_HEAD, benchmark_rows(data)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=False)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join(
        [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
        + [fmt.format(*row) for row in rows]
    )


def _cmd_report(args: argparse.Namespace) -> int:
    from symctl.pipeline.report import write_report

    out = write_report(args.directory, args.baseline)
    print(f"wrote {out / 'report.md'} and {out / 'index.html'}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from symctl.artifacts import read_json
    from symctl.config import load_config
    from symctl.pipeline.control import headline_text
    from symctl.pipeline.run import run_pipeline
    from symctl.runs import BENCHMARK_FORMAT

    config = load_config(args.config)
    budget = (config.fast() if args.fast else config).real_step_budget
    show = _progress_line(budget)
    pending = [False]  # a progress line without its newline yet

    def progress(event: dict[str, Any]) -> None:
        pending[0] = True
        show(event)

    def say(text: str) -> None:
        print(("\n" if pending[0] else "") + text, file=sys.stderr, flush=True)
        pending[0] = False

    out = run_pipeline(
        config, args.out, args.seed, args.fast, args.baseline, args.threshold, say, progress
    )
    benchmark = read_json(Path(args.out) / "benchmark.json", *BENCHMARK_FORMAT)
    print(headline_text(benchmark), end="")
    print(f"report: {out / 'report.md'} and {out / 'index.html'}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from symctl.sweep import load_spec, run_sweep

    spec = load_spec(args.spec)
    ray_only = {"address": args.address, "cpus_per_task": args.cpus_per_task}
    if args.engine == "local" and any(v is not None for v in ray_only.values()):
        raise ValueError("--address and --cpus-per-task apply to --engine ray only")

    def progress(result: Any, done: int, total: int) -> None:
        error = f": {result.error['type']}: {result.error['message']}" if result.error else ""
        print(f"[{done}/{total}] {result.name} {result.status}{error}", file=sys.stderr)

    result = run_sweep(
        spec,
        args.out,
        engine=args.engine,
        address=args.address,
        max_parallel=args.max_parallel,
        resources={"num_cpus": args.cpus_per_task} if args.cpus_per_task else None,
        progress=progress,
    )
    counts = ", ".join(f"{result.count(s)} {s}" for s in ("done", "skipped", "failed"))
    print(f"sweep in {args.out}: {counts}")
    return 1 if result.failed else 0


def _cmd_aggregate(args: argparse.Namespace) -> int:
    from symctl.sweep import write_aggregate

    write_aggregate(args.directory, fast=False if args.full_only else None)
    print((args.directory / "aggregate.md").read_text(), end="")
    return 0


def _cmd_presets(args: argparse.Namespace) -> int:
    from symctl.config import RENAMED, preset_order, preset_summary

    names = preset_order()
    width = max(map(len, names))
    for name in names:
        print(f"{name:<{width}}  {preset_summary(name)}")
    renamed = ", ".join(f"{old} -> {new}" for old, new in RENAMED.items())
    print(f"\nold names that still resolve: {renamed}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``symctl``."""
    parser = argparse.ArgumentParser(
        prog="symctl",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"symctl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    ps = sub.add_parser("presets", help="list the training presets, one line each")
    ps.set_defaults(func=_cmd_presets)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--seeds",
            type=_seeds_or_set,
            default=SEEDS,
            help="evaluation seeds, comma-separated, or a set of initial conditions: dev (the "
            "default, %(default)s) or test (held out: 100 for Burgers, 50 for NS)",
        )
        p.add_argument("--protocol", choices=PROTOCOLS, default="corrected")
        p.add_argument("--gain", type=_number(), default=5.0, help="gain of the p controller")
        p.add_argument("--json", type=_output_file, help="write the results as JSON")

    ev = sub.add_parser("evaluate", help="evaluate a baseline or a trained policy on one case")
    ev.add_argument("--env", choices=list(CASES), help="case (default for --policy: the run's)")
    ev.add_argument("--controller", choices=CONTROLLERS)
    ev.add_argument("--policy", type=Path, help="a run directory written by `symctl train`")
    common(ev)
    ev.set_defaults(func=_cmd_evaluate)

    tr = sub.add_parser("train", help="train a preset or a TOML config into a run directory")
    tr.add_argument("config", help="a preset name or a TOML file")
    tr.add_argument("--out", type=_output_directory, required=True, help="run directory to write")
    tr.add_argument("--seed", type=_integer(0), default=0)
    tr.add_argument("--fast", action="store_true", help="every budget cut (tests, quick looks)")
    tr.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted Dyna run in --out from its last checkpoint (same "
        "config, --seed and --fast)",
    )
    tr.set_defaults(func=_cmd_train)

    eq = sub.add_parser("equations", help="print and write the latent equations of a Dyna run")
    eq.add_argument("directory", type=Path, help="a run directory written by `symctl train`")
    eq.add_argument(
        "--threshold",
        type=_number(0.0),
        help="another threshold than the run's: refit the run's dense model on its buffer",
    )
    eq.add_argument(
        "--display-only",
        action="store_true",
        help="with --threshold: only hide smaller terms in the printout (no refit)",
    )
    eq.add_argument(
        "--precision", type=_integer(0), default=3, help="decimals (default: %(default)s)"
    )
    eq.add_argument("--format", choices=FORMATS, default="latex")
    eq.add_argument("--c-code", action="store_true", help="also generate C code in DIR/c/")
    eq.add_argument(
        "--model",
        type=Path,
        help="deploy this edited latent_model.json on the run's autoencoders instead (then "
        "`symctl analyze` and `symctl benchmark` use it; run without it to restore the run's)",
    )
    eq.set_defaults(func=_cmd_equations)

    an = sub.add_parser("analyze", help="equilibria, stability and LQR of a run's latent model")
    an.add_argument("directory", type=Path, help="a run directory after `symctl equations`")
    an.add_argument("--starts", type=_integer(1), default=64, help="Newton starts (Sobol points)")
    an.add_argument("--seed", type=_integer(0), default=0, help="seed of the Sobol points")
    an.set_defaults(func=_cmd_analyze)

    be = sub.add_parser("benchmark", help="race the controllers of a run on the real PDE")
    be.add_argument("directory", type=Path, help="a run directory after `symctl analyze`")
    be.add_argument(
        "--controllers",
        help="comma-separated, from " + ",".join(BENCHMARK_CONTROLLERS) + " (default: all "
        "that apply to the run)",
    )
    be.add_argument(
        "--horizon", type=_integer(1), default=20, help="MPC horizon (default: %(default)s)"
    )
    be.add_argument("--baseline", type=Path, help="a model-free run for baseline-ppo")
    be.add_argument(
        "--seeds", type=_seeds, default=SEEDS, help="evaluation seeds (default: %(default)s)"
    )
    be.add_argument("--protocol", choices=PROTOCOLS, default="corrected")
    be.set_defaults(func=_cmd_benchmark)

    rp = sub.add_parser("report", help="write the report of a run (Markdown and HTML)")
    rp.add_argument("directory", type=Path, help="a run directory after `symctl benchmark`")
    rp.add_argument("--baseline", type=Path, help="a model-free run for the learning curve")
    rp.set_defaults(func=_cmd_report)

    ru = sub.add_parser(
        "run", help="the whole pipeline: train, equations, analyze, benchmark, report"
    )
    ru.add_argument("config", help="a Dyna preset name or a TOML file")
    ru.add_argument("--out", type=_output_directory, required=True, help="run directory to write")
    ru.add_argument("--seed", type=_integer(0), default=0)
    ru.add_argument("--baseline", type=Path, help="a model-free run to race and to plot")
    ru.add_argument(
        "--threshold", type=_number(0.0), help="refit the latent model at this threshold"
    )
    ru.add_argument("--fast", action="store_true", help="every budget cut (tests only)")
    ru.set_defaults(func=_cmd_run)

    sw = sub.add_parser("sweep", help="run a grid of runs (presets x seeds x k_dyn x ...)")
    sw.add_argument("spec", type=Path, help="a sweep spec (TOML; see symctl.sweep)")
    sw.add_argument("--out", type=Path, required=True, help="directory of the sweep's runs")
    sw.add_argument("--engine", choices=("local", "ray"), default="local")
    sw.add_argument(
        "--address",
        help="Ray cluster address: HOST:PORT of the head, auto, or ray://HOST:10001 (Ray Client, "
        "needs ray[client])",
    )
    sw.add_argument(
        "--max-parallel", type=int, help="local processes at once (default: the CPU count)"
    )
    sw.add_argument("--cpus-per-task", type=float, help="Ray CPUs per point (default 1)")
    sw.set_defaults(func=_cmd_sweep)

    ag = sub.add_parser("aggregate", help="mean and std over seeds of a sweep's runs")
    ag.add_argument("directory", type=Path, help="a sweep's output directory")
    ag.add_argument("--full-only", action="store_true", help="leave out --fast runs")
    ag.set_defaults(func=_cmd_aggregate)

    lb = sub.add_parser(
        "leaderboard",
        help="every controller on the held-out test set of every case: leaderboard.json and .md",
    )
    lb.add_argument(
        "--runs",
        nargs="+",
        type=Path,
        help="run directories, or directories of runs (a sweep's); one preset's runs are its "
        "training seeds",
    )
    lb.add_argument(
        "--cases", nargs="+", help="evaluation cases, from " + ",".join(CASES) + " (default: all)"
    )
    lb.add_argument("--out", type=_output_directory, help="directory to write the leaderboard to")
    lb.add_argument(
        "--members",
        type=_integer(1),
        help="only the first N initial conditions of each test set (a quick look)",
    )
    lb.add_argument(
        "--jobs",
        type=_integer(1),
        default=1,
        help="cases evaluated at once, each in a process of its own (default 1)",
    )
    lb.add_argument(
        "--oracle",
        type=Path,
        help="directory of the oracle's results (benchmarks/oracle.py: oracle.json and "
        "actions-CASE.npz): replayed as the oracle, and every controller's gap closed",
    )
    lb.add_argument(
        "--peer-ranks",
        nargs="+",
        type=_integer(1),
        help="the DMDc ranks the dmdc-mpc peer tunes on dev (default 2 4 6 8 12 16)",
    )
    lb.add_argument("--no-peer", action="store_true", help="leave out the dmdc-mpc peer")
    lb.add_argument(
        "--from",
        dest="source",
        type=Path,
        help="re-render leaderboard.md (and --readme) from this leaderboard.json",
    )
    lb.add_argument(
        "--readme", type=Path, help="also update the headline table of this README in place"
    )
    lb.set_defaults(func=_cmd_leaderboard)

    bl = sub.add_parser("baselines", help="evaluate every classical baseline on every case")
    common(bl)
    bl.add_argument("--markdown", type=_output_file, help="also write the table as Markdown")
    bl.set_defaults(func=_cmd_baselines)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status.

    A user error (a typed symctl error, a bad config or TOML file, a file that cannot be read
    or written) ends in one line ``symctl: error: ...`` on stderr and status 2; an argument
    argparse rejects exits with 2 (``SystemExit``). Any other exception is a bug and keeps
    its traceback.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command line, for the provenance of what it writes
    try:
        return int(args.func(args))
    except (UnknownNameError, ValueError, OSError) as err:  # TOMLDecodeError is a ValueError
        print(f"symctl: error: {_describe(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nsymctl: interrupted", file=sys.stderr)
        return 130


def _describe(err: BaseException) -> str:
    """One line for a user error (an OSError names its file)."""
    if isinstance(err, OSError) and err.filename is not None and err.strerror:
        text = f"{err.filename}: {err.strerror}"
    else:
        text = str(err) or type(err).__name__
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
