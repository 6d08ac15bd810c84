"""Fixtures: the real SITL (subprocess, loopback UDP, ephemeral ports) and a link to it."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import pytest

from hexdob_gcs.link import VehicleLink, open_link
from sitl.launcher import SitlProcess


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "tests/integration/link" in str(item.fspath):
            item.add_marker(pytest.mark.integration)


@pytest.fixture(params=["pymavlink", "mavsdk"])
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


async def _open_to(sitl: SitlProcess, backend: str, **kw: Any) -> VehicleLink:
    url = sitl.client_url if backend == "pymavlink" else sitl.mavsdk_url
    link = open_link(url, backend, **kw)
    await link.open()
    try:
        await link.wait_vehicle(timeout_s=10.0)
    except BaseException:
        await link.close()
        raise
    return link


@pytest.fixture
def open_to() -> Any:
    """``await open_to(sitl, backend, **open_link_kwargs)``: an opened link that heard the vehicle."""
    return _open_to


@pytest.fixture
async def px4_sitl() -> AsyncIterator[SitlProcess]:
    async with SitlProcess(wind="thesis-sines", seed=3, gcs=False) as sitl:
        yield sitl
