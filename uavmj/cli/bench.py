"""``uavmj bench``: the throughput suite of :mod:`uavmj.benchmarks` (``python -m benchmarks``).

The command's options are the suite's (:func:`uavmj.benchmarks.__main__.add_arguments`, each
bounded); this module adds what the benchmarks layer cannot import: the output path is checked
before the suite runs (minutes), so that a ``--json`` folder or suffix fails at once.
"""

from __future__ import annotations

import argparse

from uavmj.benchmarks.__main__ import add_arguments as _suite_arguments
from uavmj.benchmarks.__main__ import run as _run_suite
from uavmj.cli.errors import JSON_SUFFIXES, check_out_file

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``uavmj bench``: the suite's."""
    _suite_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Check ``--json``, then run the suite; errors are reported by :func:`uavmj.cli.main`."""
    check_out_file(args.json, "--json", JSON_SUFFIXES)
    return _run_suite(args)
