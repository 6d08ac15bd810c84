"""URL parsing: both spellings, both directions, clear errors."""

from __future__ import annotations

import pytest

from hexdob_gcs.link import UnsupportedUrl, open_link
from hexdob_gcs.link.urls import LinkUrl, Transport, parse_url


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14540", LinkUrl(Transport.UDP_IN, "127.0.0.1", 14540)),
        ("udp:0.0.0.0:14550", LinkUrl(Transport.UDP_IN, "0.0.0.0", 14550)),
        ("udpout:10.0.0.2:14550", LinkUrl(Transport.UDP_OUT, "10.0.0.2", 14550)),
        ("tcp:127.0.0.1:5760", LinkUrl(Transport.TCP, "127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5760", LinkUrl(Transport.TCP_IN, "0.0.0.0", 5760)),
        ("/dev/ttyUSB0", LinkUrl(Transport.SERIAL, device="/dev/ttyUSB0", baud=57600)),
        ("/dev/ttyACM0,921600", LinkUrl(Transport.SERIAL, device="/dev/ttyACM0", baud=921600)),
        ("udpin://0.0.0.0:14540", LinkUrl(Transport.UDP_IN, "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14580", LinkUrl(Transport.UDP_OUT, "127.0.0.1", 14580)),
        ("udp://:14540", LinkUrl(Transport.UDP_IN, "0.0.0.0", 14540)),
        ("tcp://192.168.1.5:5760", LinkUrl(Transport.TCP, "192.168.1.5", 5760)),
        ("serial:///dev/ttyS1:115200", LinkUrl(Transport.SERIAL, device="/dev/ttyS1", baud=115200)),
        ("serial:///dev/ttyS1", LinkUrl(Transport.SERIAL, device="/dev/ttyS1", baud=57600)),
        ("udpin:127.0.0.1:0", LinkUrl(Transport.UDP_IN, "127.0.0.1", 0)),
    ],
)
def test_parses_both_spellings(url: str, expected: LinkUrl) -> None:
    got = parse_url(url)
    assert (got.transport, got.host, got.port, got.device, got.baud) == (
        expected.transport,
        expected.host,
        expected.port,
        expected.device,
        expected.baud,
    )
    assert str(got) == url


@pytest.mark.parametrize(
    "url",
    ["udpin:127.0.0.1:14540", "udpout:1.2.3.4:5", "tcp:h:1", "/dev/ttyUSB0,57600", "udpin://0.0.0.0:1", "serial:///dev/x:9600"],
)
def test_round_trips_through_either_spelling(url: str) -> None:
    u = parse_url(url)
    for rendered in (u.pymavlink(), u.mavsdk()):
        again = parse_url(rendered)
        assert (again.transport, again.host, again.port, again.device, again.baud) == (
            u.transport,
            u.host,
            u.port,
            u.device,
            u.baud,
        )


def test_mavsdk_spelling_never_has_an_empty_udpin_host() -> None:
    # MAVSDK rejects udpin://:14540
    assert parse_url("udp://:14540").mavsdk() == "udpin://0.0.0.0:14540"


@pytest.mark.parametrize(
    ("url", "fragment"),
    [
        ("http://x:1", "unknown scheme 'http'"),
        ("foo:1.2.3.4:5", "unknown scheme 'foo'"),
        ("udpbcast:1.2.3.4:5", "not supported"),
        ("udpin:1.2.3.4:abc", "port 'abc' is not a number"),
        ("udpout:1.2.3.4:0", "outside 1..65535"),
        ("udpin:1.2.3.4:70000", "outside 0..65535"),
        ("udpout::14550", "remote host is needed"),
        ("localhost", "no scheme"),
        ("", "empty"),
        ("/dev/ttyUSB0,fast", "baud rate 'fast'"),
        ("serial://", "serial device is needed"),
    ],
)
def test_bad_urls_name_the_problem_and_the_accepted_forms(url: str, fragment: str) -> None:
    with pytest.raises(UnsupportedUrl) as info:
        parse_url(url)
    msg = str(info.value)
    assert fragment in msg
    assert "udpin:HOST:PORT" in msg and "serial:///dev/ttyX" in msg


def test_open_link_rejects_bad_url_backend_and_autopilot_before_io() -> None:
    with pytest.raises(UnsupportedUrl):
        open_link("bogus://x")
    with pytest.raises(ValueError, match="backend 'grpc'"):
        open_link("udpin:127.0.0.1:0", backend="grpc")
    with pytest.raises(ValueError, match="autopilot 'inav'"):
        open_link("udpin:127.0.0.1:0", autopilot="inav")
