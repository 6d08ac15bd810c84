"""``hexdob-gcs tune SPEC.toml``: choose τ and a1 (and the velocity gains) from flights.

The command line only: the search, the flights and the written config are
:mod:`hexdob_gcs.sweep.tune` (its docstring has the ``[tune]`` keys). It takes the
options of ``sweep`` (:func:`hexdob_gcs.cli.sweep.add_common`) and ``--write``.
"""

from __future__ import annotations

import argparse

from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.cli.sweep import add_common, check_common, fly_all, out_dir


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument("--write", metavar="TOML", help="where to write the chosen controller config "
                                                   "(default OUT/[tune].output)")


def run(args: argparse.Namespace) -> ExitCode:
    # the sweep layer pulls in numpy, scipy and dask: only when tune runs
    from hexdob_gcs.sweep import tune

    check_common(args)
    return ExitCode(tune.run(args.spec, fly=lambda flights, store, label: fly_all(args, flights, store, label),
                             out_dir=lambda name: out_dir(args, name), write=args.write, dry_run=args.dry_run))
