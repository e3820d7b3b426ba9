"""Connection URLs as pymavlink takes them (udpin:, udpout:, udpbcast:, udp:, tcp:, tcpin:, a serial device):
checked without opening anything and without importing pymavlink, so a CLI can refuse a bad one at once."""

from __future__ import annotations

import importlib.util
import os

LISTEN = ("udpin:", "udp:", "tcpin:")  # schemes that bind a local port (0: any free port)
SCHEMES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcpin:", "tcp:")
_NEEDS_HOST = ("udpout:", "udpbcast:", "tcp:")


class LinkError(Exception):
    """The link could not be opened (bad URL, port in use, missing serial support)."""


def host_port(spec: str, url: str, *, listen: bool = False) -> tuple[str, int]:
    """HOST:PORT of a URL's address part; a one-line LinkError for a missing or out-of-range port."""
    host, sep, port = spec.rpartition(":")
    scheme = url[: len(url) - len(spec)] or "udpin:"
    if not sep or not port.isdigit():
        raise LinkError(f"{url}: expected {scheme}HOST:PORT")
    num = int(port)
    lo = 0 if listen else 1
    if not lo <= num <= 65535:
        raise LinkError(f"{url}: port {num} is out of range ({lo}..65535)")
    return host or "0.0.0.0", num


def is_serial(url: str) -> bool:
    """True for a serial device URL (/dev/ttyUSB0,57600 or COM3)."""
    return url.startswith("/") or url.upper().startswith("COM")


def check_url(url: str) -> str:
    """Validate a connection URL without opening anything (scheme, host:port, port range, serial baud, pyserial
    present, device exists); returns it stripped, or raises a one-line LinkError. Bare host:port means udpin."""
    url = url.strip() if isinstance(url, str) else url
    if not isinstance(url, str) or not url:
        raise LinkError(f"empty connection URL {url!r}")
    for scheme in SCHEMES:
        if url.startswith(scheme):
            host_port(url[len(scheme) :], url, listen=scheme in LISTEN)
            if scheme in _NEEDS_HOST and not url[len(scheme) :].rpartition(":")[0]:
                raise LinkError(f"{url}: {scheme[:-1]} needs a host to send to ({scheme}HOST:PORT)")
            return url
    if is_serial(url):
        device, _, baud = url.partition(",")
        if baud and (not baud.isdigit() or int(baud) <= 0):
            raise LinkError(f"{url}: bad serial baud {baud!r} (e.g. /dev/ttyUSB0,57600)")
        if importlib.util.find_spec("serial") is None:
            raise LinkError(f"{url}: serial links need pyserial: pip install 'gcs-assign[serial]'")
        if url.startswith("/") and not os.path.exists(device):
            raise LinkError(f"{url}: no such device {device}")
        return url
    if url.count(":") == 1:  # pymavlink treats bare host:port as UDP input
        host_port(url, url, listen=True)
        return url
    raise LinkError(
        f"{url}: unknown link type {url.partition(':')[0]!r} (udpin:, udpout:, tcp:, tcpin:, or /dev/ttyX[,baud])"
    )
