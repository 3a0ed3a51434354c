"""The command line of a ``benchmarks/`` script that reads a bench run: its own flags, ``--``, then the
bench's task and flags as ``semcorr bench`` takes them (``… --run DIR -- mug-rack --setting arbitrary``)."""

from __future__ import annotations

import argparse
import sys


def parse_script_args(parser: argparse.ArgumentParser, argv: list[str] | None,
                      example: str = "mug-rack --setting arbitrary") -> tuple[argparse.Namespace, list[str]]:
    """``parser``'s flags (those before the first ``--`` of ``argv``, default ``sys.argv[1:]``) and the bench's
    task and flags (those after it). Without any after ``--`` it is ``parser.error`` (exit 2) with an example."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if parser.usage is None:
        parser.usage = parser.format_usage().removeprefix("usage: ").strip() + " -- TASK [bench flags]"
    cut = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:cut])
    bench = argv[cut + 1:]
    if not bench:
        parser.error(f"give the bench run's task and flags after --, e.g. -- {example}")
    return args, bench
