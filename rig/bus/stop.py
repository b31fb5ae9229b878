"""Stopping a node: the flag its loops wait on, set by SIGINT/SIGTERM, and the exit code it leaves with."""

from __future__ import annotations

import contextlib
import signal
import threading


class StopFlag:
    """Set from a signal handler or another thread; waited on by loops."""

    def __init__(self):
        self._ev = threading.Event()
        self.reason = ""

    def set(self, reason: str = "") -> None:
        self.reason = self.reason or reason
        self._ev.set()

    def is_set(self) -> bool:
        return self._ev.is_set()

    def wait(self, timeout_s: float) -> bool:
        return self._ev.wait(timeout_s)


@contextlib.contextmanager
def stop_on_signals():
    """A StopFlag set by SIGINT/SIGTERM (the loops finish cleanly and files are closed)."""
    stop = StopFlag()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, _frame):
        stop.set(f"{signal.Signals(signum).name}")

    for s in old:
        signal.signal(s, handler)
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def exit_code(reason: str) -> int:
    """A node's exit code from why it stopped: 130 after Ctrl-C (SIGINT), as a shell reports
    an interrupted command (so that ``rig run ... && rig diagnose ...`` stops there), else 0."""
    return 130 if reason == "SIGINT" else 0
