"""Where a dashboard's page opens: the URLs to print for the address it serves on.

A dashboard on a wildcard address (``--host 0.0.0.0``: every IPv4 address of the machine; ``::``:
every IPv6 one) printed ``http://0.0.0.0:8080``, which no browser opens. It prints the loopback
URL first (the line `formation run` reads) and then the URLs at the machine's other addresses of
that family, those another machine may reach it at.
"""

from __future__ import annotations

import ipaddress
import socket
import struct
from collections.abc import Iterable
from pathlib import Path

LOOPBACK = {4: "127.0.0.1", 6: "::1"}  # where this machine opens a page served on a wildcard address, by IP version

SIOCGIFADDR = 0x8915  # Linux: an interface's IPv4 address
IF_INET6 = Path("/proc/net/if_inet6")  # Linux: the IPv6 addresses, one a line


def url(host: str, port: int) -> str:
    """``http://host:port``, an IPv6 address in brackets (http://::1:8080 is no URL)."""
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def wildcard(host: str) -> int | None:
    """The IP version of a wildcard address (0.0.0.0: 4, ::: 6, however written), else None."""
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:  # (localhost)
        return None
    return ip.version if ip.is_unspecified else None


def served_urls(host: str, port: int, addresses: Iterable[str]) -> tuple[str, list[str]]:
    """The URL to open the page at on this machine, and those at its other addresses.

    Args:
        host: the address the dashboard serves on (``--host``).
        port: the port it took.
        addresses: this machine's addresses (:func:`local_addresses`); used for a wildcard host.

    Returns:
        For a wildcard host, its loopback URL and a URL for every address of its family that
        another machine could use (loopback, link-local and unspecified ones left out), in
        address order; for any other host, its URL and none.
    """
    version = wildcard(host)
    if version is None:
        return url(host, port), []
    others = set()
    for a in addresses:
        try:
            ip = ipaddress.ip_address(a)
        except ValueError:
            continue
        if ip.version == version and not (ip.is_loopback or ip.is_link_local or ip.is_unspecified):
            others.add(ip)
    return url(LOOPBACK[version], port), [url(str(ip), port) for ip in sorted(others)]


def local_addresses() -> list[str]:
    """This machine's IP addresses, as far as it can tell without another package (Linux: each
    interface's IPv4 address, and the IPv6 addresses of /proc/net/if_inet6); [] elsewhere."""
    out: list[str] = []
    try:
        import fcntl

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _index, name in socket.if_nameindex():
                try:
                    answer = fcntl.ioctl(s.fileno(), SIOCGIFADDR, struct.pack("256s", name.encode()[:15]))
                except OSError:  # (an interface without an IPv4 address)
                    continue
                out.append(socket.inet_ntoa(answer[20:24]))
    except (ImportError, OSError):
        pass
    try:
        for line in IF_INET6.read_text().splitlines():
            field = line.split()[0] if line.split() else ""
            if len(field) == 32:
                out.append(str(ipaddress.IPv6Address(int(field, 16))))
    except (OSError, ValueError):
        pass
    return out
