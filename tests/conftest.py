"""Suite-wide set-up.

Several tests press Ctrl-C on a child process (``fly``, ``sweep``, a tlog writer) and
check what it leaves behind. A shell that starts a job in the background without job
control (``bash tests/run.sh &``, ``nohup``) sets SIGINT to *ignored*, and an ignored
signal stays ignored across ``exec``: the children would never see the Ctrl-C and those
tests would fail for a reason that is not the product's. The suite restores SIGINT to
Python's own handler, as in a terminal, so that children start with its default.

The model store (``$HEXDOB_MODEL_STORE``) is a fresh folder of each test's own (and of the
test process's, for what runs outside a test), inherited by the commands the tests start:
no test reads or writes the user's store, nor sees a model another test stored, and every
flight meets a vehicle the app has not stored a model of unless the test stores one.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile

import pytest


def pytest_configure(config: pytest.Config) -> None:
    os.environ["HEXDOB_MODEL_STORE"] = tempfile.mkdtemp(prefix="hexdob-test-store-")
    config.stash[_PROCESS_STORE] = os.environ["HEXDOB_MODEL_STORE"]


def pytest_unconfigure(config: pytest.Config) -> None:
    folder = config.stash.get(_PROCESS_STORE, None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


_PROCESS_STORE = pytest.StashKey[str]()


@pytest.fixture(autouse=True)
def _own_model_store(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test its own empty model store (a test may point it elsewhere itself)."""
    monkeypatch.setenv("HEXDOB_MODEL_STORE", str(tmp_path_factory.mktemp("model-store")))
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


#: Files that run the autopilots' own SITLs (ArduPilot, PX4): one xdist group, so they
#: run one after another on one worker (each is a real-time simulator with processes of
#: its own; two at once on a 2-core machine slow each other past their bounds) while the
#: other workers fly the bundled SITL.
PEER_FILES = (
    "tests/integration/real/",
    "tests/integration/peers/",
    "tests/bench/test_bench_peer.py",
    "tests/integration/proxy/test_proxy_ardupilot.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group the tests for ``--dist loadgroup`` (tests/run.sh): a file's tests stay on one
    worker (they share its module-scoped SITL), and the peer files share one worker."""
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        path = item.nodeid.split("::", 1)[0]
        group = "peers" if path.startswith(PEER_FILES) else path
        item.add_marker(pytest.mark.xdist_group(group))
