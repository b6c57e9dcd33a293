"""Where the wall time of a leaderboard goes, from its progress log (a benchmark, not a test).

Run: ``.venv/bin/python benchmarks/leaderboard_breakdown.py [LOG] [--leaderboard JSON]``
(defaults: ``results/leaderboard/progress.log`` and the ``leaderboard.json`` beside it).

``symctl leaderboard`` prints one line per evaluation on the ``test`` initial conditions
(``CASE: CONTROLLER: MEAN per step (SECONDS s)``) and per tuning on ``dev``
(``CASE: tuned the WHAT on dev: VALUE (SECONDS s)``); with ``--jobs 2`` they go to stderr,
so the log is ``symctl leaderboard --runs runs/leaderboard --oracle results/oracle --out
results/leaderboard --jobs 2 2> runs/leaderboard.log``, copied to
``results/leaderboard/progress.log`` once the leaderboard is written (redirected into the
tracked file itself, the log would make the tree the leaderboard records dirty).

This sums those seconds by kind of controller (a learned run's ``PRESET/nmpc`` counts as
``nmpc``; its evaluation covers every training seed's run) and by case, and prints two
Markdown tables. The seconds are each job's own, so with two jobs they add up to about
twice the leaderboard's wall time (``wall_time_s`` of its JSON).
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

EVALUATION = re.compile(r"^(?P<case>[\w-]+): (?P<name>\S+): \S+ per step \((?P<s>[\d.]+) s\)$")
TUNING = re.compile(
    r"^(?P<case>[\w-]+): tuned the (?P<what>.+) on (?P<on>dev|the tuning seeds): .* "
    r"\((?P<s>[\d.]+) s\)$"
)


def breakdown(lines: list[str]) -> tuple[dict[str, float], dict[str, float], dict[str, int]]:
    """Seconds by kind and by case, and the evaluations per kind, of a progress log."""
    by_kind: dict[str, float] = defaultdict(float)
    by_case: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    for line in lines:
        line = line.strip()
        if match := EVALUATION.match(line):
            kind = match["name"].rsplit("/", 1)[-1]
        elif match := TUNING.match(line):
            kind = f"tuning on {match['on']}: {match['what']}"
        else:
            continue
        seconds = float(match["s"])
        by_kind[kind] += seconds
        by_case[match["case"]] += seconds
        count[kind] += 1
    return by_kind, by_case, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", default="results/leaderboard/progress.log")
    parser.add_argument("--leaderboard", help="its leaderboard.json (default: beside the log)")
    args = parser.parse_args()
    log = Path(args.log)
    by_kind, by_case, count = breakdown(log.read_text().splitlines())
    if not by_kind:
        raise SystemExit(f"{log}: no evaluation or tuning lines of `symctl leaderboard` found")
    total = sum(by_kind.values())
    board = Path(args.leaderboard) if args.leaderboard else log.with_name("leaderboard.json")
    if board.exists():
        wall = json.loads(board.read_text())["wall_time_s"]
        print(f"{board}: wall time {wall:.0f} s; the jobs' seconds below: {total:.0f} s\n")
    print("| controller | evaluations | seconds | share | per evaluation |")
    print("|---|---|---|---|---|")
    for kind, seconds in sorted(by_kind.items(), key=lambda kv: -kv[1]):
        print(
            f"| {kind} | {count[kind]} | {seconds:.0f} s | {seconds / total:.0%} | "
            f"{seconds / count[kind]:.1f} s |"
        )
    print("\n| case | seconds | share |")
    print("|---|---|---|")
    for case, seconds in sorted(by_case.items(), key=lambda kv: -kv[1]):
        print(f"| {case} | {seconds:.0f} s | {seconds / total:.0%} |")


if __name__ == "__main__":
    main()
