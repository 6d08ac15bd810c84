"""``hexdob-gcs``: one module per command (``add_arguments(parser)``, ``run(args) -> ExitCode``);
the dispatcher is :mod:`.main`, the shared options :mod:`.options`, the exit codes :mod:`.exits`."""

from hexdob_gcs.cli.main import main

__all__ = ["main"]
