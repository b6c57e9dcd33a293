r"""Two leaderboards' learned controllers against each other on ``test``, paired.

Run on two leaderboard directories (``symctl leaderboard --out DIR`` writes
``DIR/values.json``), for example the committed one and one of runs trained with a changed
preset::

    python benchmarks/leaderboard_pairs.py results/leaderboard OTHER_DIR \
        [--labels before after] [--markdown FILE]

For every case and every learned controller (``preset/controller``) in both, per window:
each initial condition's per-step reward averaged over the training seeds, and the paired
difference ``after - before`` over the initial conditions with its 95 % bootstrap interval
(:func:`symctl.evaluation.paired_difference`). The training seeds of the two leaderboards
are different runs, so they are averaged, not paired; a controller whose values are the same
in both (the same runs) is left out. A question asked of ``dev`` is
answered here without any choice made on ``test``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from symctl.evaluation import paired_difference
from symctl.results import read_result

FORMAT = ("symctl-leaderboard-values", 1)


def _values(directory: Path) -> dict:
    return read_result(directory / "values.json", FORMAT)["cases"]


def pair_table(
    before: Path,
    after: Path,
    labels: tuple[str, str],
    only: tuple[str, ...] | None = None,
) -> list[str]:
    """One Markdown table: every shared learned controller (or those named), case and window."""
    old, new = _values(before), _values(after)
    lines = [
        f"| case | controller | window | {labels[0]} | {labels[1]} | {labels[1]} - {labels[0]} |",
        "|---|---|---|---:|---:|---|",
    ]
    for case, entries in new.items():
        for name, windows in entries.items():
            if "/" not in name or name not in old.get(case, {}):
                continue
            if only is not None and name.split("/")[1] not in only:
                continue
            if old[case][name] == windows:
                continue  # the same runs in both: nothing to compare
            for window, seeds in windows.items():
                a = np.mean(np.asarray(old[case][name][window], dtype=float), axis=0)
                b = np.mean(np.asarray(seeds, dtype=float), axis=0)
                diff = paired_difference(b, a)
                low, high = diff.ci95
                lines.append(
                    f"| `{case}` | `{name}` | {window} | {a.mean():.4g} | {b.mean():.4g} "
                    f"| {diff.mean:+.4g} [{low:+.4g}, {high:+.4g}] |"
                )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--labels", nargs=2, default=("before", "after"))
    parser.add_argument("--markdown", type=Path, help="also write the table to this file")
    parser.add_argument("--controllers", nargs="*", help="only these (ppo, nmpc, lmpc, lqr)")
    args = parser.parse_args()
    only = None if args.controllers is None else tuple(args.controllers)
    lines = pair_table(args.before, args.after, (args.labels[0], args.labels[1]), only)
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
