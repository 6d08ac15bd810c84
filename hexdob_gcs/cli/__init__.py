"""``hexdob-gcs``: one module per command (``add_arguments(parser)``, ``run(args) -> int``);
the dispatcher is :mod:`.main`."""

from hexdob_gcs.cli.main import main

__all__ = ["main"]
