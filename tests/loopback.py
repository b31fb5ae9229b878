"""Loopback buses for tests, and waiting for a condition instead of sleeping.

A port picked free is closed before a node takes it, so another process may take it
meanwhile; the node that opens a test's bus therefore insists on listening
(``listening_session``, ``rig ... --listen``): a stolen port fails loudly instead of
joining another zenoh network."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Callable

from rig import bus


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def listening_session(tries: int = 5):
    """(a session listening on a free loopback port, its endpoint): the test's own bus, which
    the nodes it starts join. Another port when the one picked was taken meanwhile."""
    for _ in range(tries):
        ep = free_endpoint()
        try:
            return bus.open_session(endpoint=ep, listen=True), ep
        except bus.BusError as e:
            err = e
    raise err


def plain_listening_peer(tries: int = 5):
    """(a plain zenoh peer session, not ``rig.bus``'s: an outside listener, listening on a
    free loopback port, its endpoint). Another port when the one picked was taken meanwhile."""
    import zenoh

    for _ in range(tries):
        ep = free_endpoint()
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([ep]))
        try:
            return zenoh.open(c), ep
        except zenoh.ZError as e:
            err = e
    raise err


def until(cond: Callable[[], object], timeout_s: float = 5.0, every_s: float = 0.01) -> bool:
    """Poll ``cond`` until it holds or ``timeout_s`` passes; its last value, as a bool."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(every_s)
    return bool(cond())


def wait_node(session, key: str, timeout_s: float = 30.0) -> None:
    """Assert that the liveliness token ``key`` (a node up: ``rig/<id>/node/<node>``, declared
    once its subscriptions are) appears within ``timeout_s``."""
    seen = bus.StopFlag()
    sub = bus.watch_liveliness(session, key, lambda k, alive: alive and seen.set(k))
    try:
        assert seen.wait(timeout_s), f"{key} never came up"
    finally:
        sub.undeclare()
