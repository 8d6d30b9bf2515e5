"""The URLs a dashboard prints for the address it serves on (dashboard.urls)."""

from __future__ import annotations

import ipaddress

from dashboard.urls import local_addresses, served_urls, url, wildcard

ADDRESSES = ["127.0.0.1", "192.0.2.7", "10.0.0.5", "169.254.3.4", "::1", "fe80::1", "2001:db8::5", "fd00::2", "x"]


def test_a_wildcard_host_prints_its_loopback_url_then_the_machines_other_addresses():
    """http://0.0.0.0:8080 opens in no browser."""
    assert served_urls("0.0.0.0", 8080, ADDRESSES) == (
        "http://127.0.0.1:8080", ["http://10.0.0.5:8080", "http://192.0.2.7:8080"])
    assert served_urls("::", 8081, ADDRESSES) == (
        "http://[::1]:8081", ["http://[2001:db8::5]:8081", "http://[fd00::2]:8081"])
    assert served_urls("0:0::0", 8081, []) == ("http://[::1]:8081", [])  # (however it is written)
    assert wildcard("0.0.0.0") == 4 and wildcard("::") == 6 and wildcard("127.0.0.1") is None
    assert wildcard("localhost") is None


def test_any_other_host_prints_its_own_url():
    assert served_urls("127.0.0.1", 8080, ADDRESSES) == ("http://127.0.0.1:8080", [])
    assert served_urls("192.0.2.7", 9000, ADDRESSES) == ("http://192.0.2.7:9000", [])
    assert served_urls("::1", 8080, ADDRESSES) == ("http://[::1]:8080", [])
    assert served_urls("localhost", 8080, ADDRESSES) == ("http://localhost:8080", [])
    assert url("2001:db8::5", 1) == "http://[2001:db8::5]:1"


def test_this_machines_addresses_are_ip_addresses_loopback_among_them():
    found = local_addresses()
    assert all(ipaddress.ip_address(a) for a in found)
    assert "127.0.0.1" in found  # (Linux: lo has it)
