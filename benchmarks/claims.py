"""Which of the claims made on the ``dev`` seeds survive on the held-out ``test`` set.

Run on the leaderboard whose per-initial-condition values it reads (nothing is evaluated
again). The claims name the controllers of the leaderboard of commit 5ace47a (the
``*-k5-conserved`` presets and their variants, before the presets were renamed), so its
values are the input::

    git show 5ace47a:results/leaderboard/values.json > old-values.json
    .venv/bin/python benchmarks/claims.py --values old-values.json \
        --json results/claims.json --markdown reports/ablations/claims-on-test.md

Each claim the README and the reports made from the five ``dev`` seeds (and held-out
training seeds) is restated as a paired comparison on ``test``: a controller against the one
the claim names, per initial condition, over the controller's training seeds. The list is
the published one (README "Status", reports/ablations/conserved-control.md,
reports/ablations/warmup-ten-seeds.md), fixed before the test set was evaluated; the verdicts are
Holm-corrected over the whole list. A claim that a controller beats another *survives* when
the verdict is ``beats``; a claim of a tie cannot be confirmed (not separated does not show
equivalence) and is reported as it comes out.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from symctl.artifacts import atomic_write_text
from symctl.evaluation import holm_adjust, holm_verdicts
from symctl.pipeline.leaderboard import paired_from_values, read_values
from symctl.results import read_result, write_result

CLAIMS_FORMAT = ("symctl-claims", 1)
_CONSERVED = {
    "burgers-fo": "burgers-fo-k5-conserved",
    "burgers-po": "burgers-po-k5-conserved",
    "burgers-fo-nu001": "burgers-fo-nu001-k5-conserved",
    "burgers-po-nu001": "burgers-po-nu001-k5-conserved",
}
_WARMUP = {
    "burgers-fo": "fo-k5-conserved-warmup1400",
    "burgers-po": "po-k5-conserved-warmup1400",
    "burgers-fo-nu001": "fo-nu001-k5-conserved-warmup1400",
    "burgers-po-nu001": "po-nu001-k5-conserved-warmup1400",
}
_RESIDUAL = "fo-nu001-k5-residual-conserved-warmup1400"


def claims() -> list[dict[str, Any]]:
    """The published claims: what was said, where, and the comparison that tests it."""
    found = []

    def claim(text: str, source: str, case: str, window: str, name: str, ref: str, said: str):
        found.append(
            {
                "claim": text,
                "source": source,
                "case": case,
                "window": window,
                "controller": name,
                "reference": ref,
                "said": said,
            }
        )

    source = "README status; reports/ablations/conserved-control.md"
    for case in ("burgers-fo", "burgers-po", "burgers-po-nu001"):
        preset = _CONSERVED[case]
        for controller in ("ppo", "nmpc", "lqr"):
            for window in ("train", "extrapolation"):
                text = f"{preset} {controller} beats P (k = 5)"
                claim(text, source, case, window, f"{preset}/{controller}", "p", "beats")
    preset = _CONSERVED["burgers-fo-nu001"]
    claim(
        f"{preset} ppo ties P (k = 5)",
        source,
        "burgers-fo-nu001",
        "train",
        f"{preset}/ppo",
        "p",
        "not separated",
    )
    for controller in ("ppo", "nmpc", "lqr"):
        claim(
            f"{preset} {controller} beats P (k = 5)",
            "reports/ablations/conserved-control.md",
            "burgers-fo-nu001",
            "extrapolation",
            f"{preset}/{controller}",
            "p",
            "beats",
        )
    for case, variant in _WARMUP.items():
        claim(
            f"a 1400-step warm-up helps: {variant} ppo beats {_CONSERVED[case]} ppo",
            "README status; reports/ablations/warmup-ten-seeds.md",
            case,
            "train",
            f"{variant}/ppo",
            f"{_CONSERVED[case]}/ppo",
            "beats",
        )
    claim(
        f"{_RESIDUAL} ppo beats P (k = 5)",
        "README status; reports/ablations/warmup-ten-seeds.md",
        "burgers-fo-nu001",
        "train",
        f"{_RESIDUAL}/ppo",
        "p",
        "beats",
    )
    return found


def check(values: dict[str, Any]) -> list[dict[str, Any]]:
    """Every claim with its paired difference on ``test`` and the Holm-corrected verdict."""
    listed = claims()
    differences = {}
    for i, c in enumerate(listed):
        differences[str(i)] = paired_from_values(
            values, c["case"], c["window"], c["controller"], c["reference"]
        )
    verdicts = holm_verdicts(differences)
    adjusted = holm_adjust([d.p_value for d in differences.values()])
    for (key, diff), p_holm in zip(differences.items(), adjusted, strict=True):
        c = listed[int(key)]
        c.update(
            diff=diff.mean,
            ci95=list(diff.ci95),
            p_value=diff.p_value,
            p_holm=float(p_holm),
            verdict=verdicts[key],
            survives=verdicts[key] == c["said"],
        )
    return listed


def markdown(data: dict[str, Any]) -> str:
    """The claims table, from ``results/claims.json``."""
    prov = data["provenance"]
    rows = data["claims"]
    kept = sum(c["survives"] for c in rows)
    lines = [
        f"<!-- generated by `{prov['command']}` from {data['values']} -->",
        "",
        "# The dev-seed claims on the held-out test set",
        "",
        f"{kept} of {len(rows)} claims come out on `test` as they were made on the `dev` seeds. "
        "Each row pairs the controller with the one the claim names on the same 100 `test` "
        "initial conditions (three training seeds per learned controller, two-level "
        "bootstrap); verdicts are Holm-corrected over the whole list. A claimed tie cannot be "
        "confirmed: *not separated* does not show equivalence.",
        "",
        "| claim | source | case | window | difference per step [95 % CI] | verdict (Holm) "
        "| as claimed |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in rows:
        ci = f"[{c['ci95'][0]:+.3g}, {c['ci95'][1]:+.3g}]"
        lines.append(
            f"| {c['claim']} | {c['source']} | `{c['case']}` | {c['window']} | "
            f"{c['diff']:+.3g} {ci} | {c['verdict']} | {'yes' if c['survives'] else '**no**'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--values", type=Path, default=Path("results/leaderboard/values.json"))
    parser.add_argument("--json", type=Path, default=Path("results/claims.json"))
    parser.add_argument(
        "--markdown", type=Path, default=Path("reports/ablations/claims-on-test.md")
    )
    args = parser.parse_args()
    listed = check(read_values(args.values))
    command = "python benchmarks/claims.py" + "".join(
        f" --{k} {v}" for k, v in (("values", args.values), ("json", args.json))
    )
    command += f" --markdown {args.markdown}"
    write_result(args.json, CLAIMS_FORMAT, {"values": str(args.values), "claims": listed}, command)
    atomic_write_text(args.markdown, markdown(read_result(args.json, CLAIMS_FORMAT)))
    for c in listed:
        mark = "survives" if c["survives"] else "WITHDRAWN"
        print(f"{mark:10s} {c['case']:18s} {c['window']:13s} {c['claim']}: {c['verdict']}")


if __name__ == "__main__":
    main()
