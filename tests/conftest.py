"""Suite-wide set-up.

Several tests press Ctrl-C on a child process (``fly``, ``sweep``, a tlog writer) and
check what it leaves behind. A shell that starts a job in the background without job
control (``bash tests/run.sh &``, ``nohup``) sets SIGINT to *ignored*, and an ignored
signal stays ignored across ``exec``: the children would never see the Ctrl-C and those
tests would fail for a reason that is not the product's. The suite restores SIGINT to
Python's own handler, as in a terminal, so that children start with its default.
"""

from __future__ import annotations

import signal

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
