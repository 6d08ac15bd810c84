"""Connection URLs: one parser for the pymavlink and the MAVSDK spellings.

Accepted forms (``H`` host, ``P`` port)::

    pymavlink            MAVSDK                  meaning
    udpin:H:P            udpin://H:P             bind H:P, learn the peer from the first packet
    udp:H:P              udp://H:P, udp://:P     same as udpin (pymavlink's and MAVSDK's alias)
    udpout:H:P           udpout://H:P            send to H:P from an ephemeral local port
    tcp:H:P              tcp://H:P               connect to a TCP server at H:P
    tcpin:H:P            tcpin://H:P             listen on H:P, serve the first client
    /dev/ttyUSB0[,baud]  serial:///dev/ttyUSB0[:baud]   serial device (default 57600 baud)
    COM3[,baud]          serial://COM3[:baud]

Both spellings parse into the same :class:`LinkUrl`, which can render itself back in
either spelling (:meth:`LinkUrl.pymavlink`, :meth:`LinkUrl.mavsdk`), so either backend
accepts either form.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from hexdob_gcs.link.base import UnsupportedUrl

DEFAULT_BAUD = 57600

ACCEPTED_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
    "/dev/ttyX[,BAUD], udpin://HOST:PORT, udpout://HOST:PORT, udp://[HOST]:PORT, "
    "tcp://HOST:PORT, serial:///dev/ttyX[:BAUD]"
)


class Transport(enum.Enum):
    """How the bytes move."""

    UDP_IN = "udpin"  # bind locally, reply to whoever spoke last
    UDP_OUT = "udpout"  # send to a fixed remote
    TCP = "tcp"  # TCP client
    TCP_IN = "tcpin"  # TCP server (first client)
    SERIAL = "serial"


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection URL.

    ``host``/``port`` are the local bind address for ``UDP_IN``/``TCP_IN`` and the
    remote address otherwise; ``device``/``baud`` are set for ``SERIAL`` only.
    """

    transport: Transport
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD
    original: str = ""

    def pymavlink(self) -> str:
        """This URL in pymavlink's spelling (``udpin:H:P``, ``/dev/ttyX,baud``)."""
        if self.transport is Transport.SERIAL:
            return f"{self.device},{self.baud}"
        return f"{self.transport.value}:{self.host}:{self.port}"

    def mavsdk(self) -> str:
        """This URL in MAVSDK's spelling (``udpin://H:P``, ``serial:///dev/ttyX:baud``)."""
        if self.transport is Transport.SERIAL:
            return f"serial://{self.device}:{self.baud}"
        host = self.host
        if self.transport is Transport.UDP_IN and host in ("", "0.0.0.0"):
            # MAVSDK rejects an empty host in udpin://; 0.0.0.0 is what it wants.
            host = "0.0.0.0"
        return f"{self.transport.value}://{host}:{self.port}"

    def __str__(self) -> str:
        return self.original or self.pymavlink()


_SCHEMES = {
    "udpin": Transport.UDP_IN,
    "udp": Transport.UDP_IN,
    "udpout": Transport.UDP_OUT,
    "udpbcast": None,  # recognised so the error can say it is not supported
    "tcp": Transport.TCP,
    "tcpin": Transport.TCP_IN,
}

_SERIAL_DEVICE = re.compile(r"^(/dev/[^,:\s]+|COM\d+)$", re.IGNORECASE)


def _bad(url: str, why: str) -> UnsupportedUrl:
    return UnsupportedUrl(f"cannot use connection URL {url!r}: {why}; accepted forms: {ACCEPTED_FORMS}", why)


def _port(url: str, text: str, bind: bool) -> int:
    if not text.isdigit():
        raise _bad(url, f"port {text!r} is not a number")
    port = int(text)
    # port 0 = "any free port", meaningful only where we bind (udpin/tcpin)
    if not (0 if bind else 1) <= port < 65536:
        raise _bad(url, f"port {port} is outside {'0' if bind else '1'}..65535")
    return port


def _baud(url: str, text: str) -> int:
    if not text.isdigit() or int(text) <= 0:
        raise _bad(url, f"baud rate {text!r} is not a positive number")
    return int(text)


def _host_port(url: str, transport: Transport, rest: str) -> LinkUrl:
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        raise _bad(url, "expected HOST:PORT after the scheme")
    host = host.strip("[]")
    if not host:
        if transport in (Transport.UDP_OUT, Transport.TCP):
            raise _bad(url, "a remote host is needed (e.g. 127.0.0.1)")
        host = "0.0.0.0"
    bind = transport in (Transport.UDP_IN, Transport.TCP_IN)
    return LinkUrl(transport, host=host, port=_port(url, port_text, bind), original=url)


def parse_url(url: str) -> LinkUrl:
    """Parse a pymavlink- or MAVSDK-style connection URL.

    Raises
    ------
    UnsupportedUrl
        For an unknown scheme or a malformed address; the message names the accepted forms.
    """
    text = url.strip()
    if not text:
        raise _bad(url, "it is empty")
    # MAVSDK style: scheme://rest
    if "://" in text:
        scheme, _, rest = text.partition("://")
        scheme = scheme.lower()
        if scheme == "serial":
            if not rest:
                raise _bad(url, "a serial device is needed, e.g. serial:///dev/ttyUSB0:57600")
            dev, sep, baud_text = rest.rpartition(":")
            if sep and baud_text.isdigit() and dev:
                return LinkUrl(Transport.SERIAL, device=dev, baud=_baud(url, baud_text), original=url)
            return LinkUrl(Transport.SERIAL, device=rest, original=url)
        transport = _SCHEMES.get(scheme)
        if transport is None:
            raise _bad(url, f"unknown scheme {scheme!r}")
        return _host_port(url, transport, rest)
    # serial device path, pymavlink style: /dev/ttyUSB0[,baud]
    dev, sep, baud_text = text.partition(",")
    if _SERIAL_DEVICE.match(dev):
        return LinkUrl(
            Transport.SERIAL, device=dev, baud=_baud(url, baud_text) if sep else DEFAULT_BAUD, original=url
        )
    # pymavlink style: scheme:host:port
    scheme, sep, rest = text.partition(":")
    transport = _SCHEMES.get(scheme.lower()) if sep else None
    if transport is None:
        if sep and scheme.lower() in _SCHEMES:
            raise _bad(url, f"scheme {scheme!r} is not supported")
        raise _bad(url, f"unknown scheme {scheme!r}" if sep else "no scheme")
    return _host_port(url, transport, rest)
