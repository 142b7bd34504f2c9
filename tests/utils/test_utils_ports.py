"""utils.ports: free ports, and which hosts are this host's loopback."""

from __future__ import annotations

import socket

import pytest

from teleop_aog.utils.ports import free_port, is_loopback


@pytest.mark.parametrize("host, loopback", [
    ("localhost", True), ("127.0.0.1", True), ("127.5.6.7", True), ("::1", True), ("[::1]", True),
    ("0.0.0.0", False), ("10.0.0.1", False), ("::", False), ("example.org", False), ("localhost.example.org", False),
    ("", False),
])
def test_loopback_hosts(host, loopback):
    assert is_loopback(host) is loopback


def test_a_free_port_can_be_bound():
    port = free_port()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))
