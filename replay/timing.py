"""The machine's own timing floor, measured alongside a timed replay.

A 1× replay is judged by when its messages reach another process (the recorder's
receive times against the log's). No replay can do better than this machine lets a
process wake at a given time and hand something to another process: on a shared or
virtual machine (CPU steal, other jobs) a plain sleeping loop can wake tens of ms late.
``Floor`` measures exactly that, with no zenoh and none of our code: one process sleeps
until each due time (a sleep, then a short spin, as ``replay.replayer`` waits) and
writes it to a pipe; another, blocked on the pipe, notes when it arrives. Both clocks are
``CLOCK_MONOTONIC``, shared by the processes of one machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence

import numpy as np

SPIN_S = 0.001

_SLEEPER = r"""
import os, struct, sys, time
offsets = [float(x) for x in sys.stdin.read().split()]
spin = float(sys.argv[1])
out = os.fdopen(1, "wb", buffering=0)
t0 = time.monotonic() + float(sys.argv[2])
for off in offsets:
    due = t0 + off
    now = time.monotonic()
    if due - now > spin:
        time.sleep(due - now - spin)
    while time.monotonic() < due:
        pass
    out.write(struct.pack("<dd", due, time.monotonic()))
"""

_RECEIVER = r"""
import json, os, struct, time
inp = os.fdopen(0, "rb", buffering=0)
woke, got, at = [], [], []
while True:
    b = inp.read(16)
    if len(b) < 16:
        break
    t = time.monotonic()
    at.append(time.time_ns())
    due, sent = struct.unpack("<dd", b)
    woke.append(sent - due)
    got.append(t - due)
print(json.dumps({"woke": woke, "got": got, "at_ns": at}))
"""


class Floor:
    """Start the two processes now; the first due time is ``lead_s`` from now, then one at
    each of ``offsets_s`` (seconds, ascending). ``result()`` waits for the end."""

    def __init__(self, offsets_s: Sequence[float], *, lead_s: float = 0.2):
        self.offsets = np.asarray(offsets_s, float)
        self._sleeper = subprocess.Popen([sys.executable, "-c", _SLEEPER, str(SPIN_S), str(lead_s)],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._receiver = subprocess.Popen([sys.executable, "-c", _RECEIVER], stdin=self._sleeper.stdout,
                                          stdout=subprocess.PIPE, text=True)
        self._sleeper.stdout.close()
        self._sleeper.stdin.write(" ".join(f"{x:.9f}" for x in self.offsets).encode())
        self._sleeper.stdin.close()

    def result(self, timeout_s: float = 120.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per due time: how late the sleeper woke and how late the receiver had it
        (seconds), and the wall-clock time it had it (``time.time_ns()``, to compare with
        a recorder's receive times)."""
        out, _ = self._receiver.communicate(timeout=timeout_s)
        self._sleeper.wait(timeout_s)
        d = json.loads(out)
        return np.array(d["woke"]), np.array(d["got"]), np.array(d["at_ns"], np.int64)


def jitter_ms(late_s: np.ndarray) -> np.ndarray:
    """|lateness − its median| in ms: a constant latency is not a timing error."""
    e = np.asarray(late_s, float)
    return np.abs(e - np.median(e)) * 1e3
