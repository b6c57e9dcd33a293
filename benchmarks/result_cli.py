"""The command line of the benchmarks that write a result: measure and write, or re-render.

Each such benchmark takes ``--json`` (default ``results/<name>.json``), ``--markdown``
(default ``reports/<name>.md``) and ``--from JSON``, which only re-renders the Markdown from
a committed result. Otherwise :func:`run` records the provenance of the code before it
measures (so that the commit written is the code that ran), writes the JSON
(:func:`symctl.results.write_result`) and renders the Markdown from what it wrote.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from symctl.artifacts import atomic_write_text
from symctl.results import provenance, read_result, write_result


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """A parser described by ``doc``'s first paragraph, with the three result options."""
    out = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    out.add_argument("--json", type=Path, default=Path(f"results/{name}.json"))
    out.add_argument("--markdown", type=Path, default=Path(f"reports/{name}.md"))
    out.add_argument("--from", dest="source", type=Path, help="only re-render this JSON")
    return out


def run(
    options: argparse.ArgumentParser,
    argv: Sequence[str] | None,
    script: str,
    fmt: tuple[str, int],
    markdown: Callable[[dict[str, Any]], str],
    measure: Callable[[argparse.Namespace], dict[str, Any]],
) -> None:
    """Parse ``argv``; re-render with ``--from``, else measure, write and render.

    ``measure(args)`` returns the result's data (without its format and provenance);
    ``script`` is the benchmark's path as the recorded command names it.
    """
    args = options.parse_args(argv)
    if args.source is not None:
        atomic_write_text(args.markdown, markdown(read_result(args.source, fmt)))
        return
    used = sys.argv[1:] if argv is None else list(argv)
    command = shlex.join(["python", script, *used])
    origin = provenance(command)
    data = measure(args)
    write_result(args.json, fmt, data, command, origin=origin)
    atomic_write_text(args.markdown, markdown(read_result(args.json, fmt)))
    print(f"wrote {args.json} and {args.markdown}", file=sys.stderr, flush=True)


def interval_cell(entry: dict[str, Any], digits: int = 3) -> str:
    """``mean [low, high]`` of an entry with ``mean`` and ``ci95``, signed, ``digits`` figures."""
    low, high = entry["ci95"]
    return f"{entry['mean']:+.{digits}g} [{low:+.{digits}g}, {high:+.{digits}g}]"
