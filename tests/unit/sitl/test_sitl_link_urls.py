"""The SITL's link addresses: the app's URL parser, limited to UDP, in the SITL's words
(the option, the value, why, the two forms)."""

from __future__ import annotations

import pytest

from hexdob_gcs.link.base import LinkError
from sitl.mavlink_face import parse_link_url


@pytest.mark.parametrize(("url", "why"), [
    ("14540", "no scheme"),
    ("tcp:127.0.0.1:5760", "unsupported scheme 'tcp'"),
    ("/dev/ttyUSB0", "unsupported scheme 'serial'"),
    ("udpin:127.0.0.1:x", "port 'x' is not a number"),
    ("udpout:127.0.0.1:0", "port 0 is outside 1..65535"),
])
def test_sitl_urls_name_the_option_the_value_and_the_forms(url: str, why: str) -> None:
    with pytest.raises(LinkError) as info:
        parse_link_url(url, "--gcs")
    text = str(info.value)
    assert text.startswith(f"--gcs {url!r}: {why}; use udpin:HOST:PORT or udpout:HOST:PORT"), text


def test_sitl_takes_both_spellings() -> None:
    assert parse_link_url("udp:127.0.0.1:0").pymavlink() == "udpin:127.0.0.1:0"
    assert parse_link_url("udpout://127.0.0.1:14540").pymavlink() == "udpout:127.0.0.1:14540"
