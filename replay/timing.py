"""The machine's own timing floor, measured alongside a timed replay.

A 1× replay is judged by when its messages reach another process (the recorder's
receive times against the log's). No replay can do better than this machine lets a
process wake at a given time and hand something to another process: on a shared or
virtual machine (CPU steal, other jobs) a plain sleeping loop can wake tens of ms late.
``Floor`` measures exactly that, with no zenoh and none of our code: one process sleeps
until each due time (a sleep, then a short spin, as ``replay.replayer`` waits) and
writes it to a pipe; another, blocked on the pipe, notes when it arrives. Both clocks are
``CLOCK_MONOTONIC``, shared by the processes of one machine.

``ZenohFloor`` is the library's floor: the same schedule and payload sizes put with plain
zenoh (peer to peer on loopback, reliable, BLOCK, express: the 1× replay's QoS) from one
process to a subscriber in another, with none of our code. On this 2-core VM it was
tens of ms off at p99 at times (puts blocking up to ~50 ms), which no replay built on
zenoh can beat.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections.abc import Sequence

import numpy as np

SPIN_S = 0.001

# how both sending processes wait for a due time: a sleep, then a short spin
_WAIT_UNTIL = r"""
import time
def wait_until(due, spin):
    now = time.monotonic()
    if due - now > spin:
        time.sleep(due - now - spin)
    while time.monotonic() < due:
        pass
"""

_SLEEPER = _WAIT_UNTIL + r"""
import os, struct, sys
offsets = [float(x) for x in sys.stdin.read().split()]
spin = float(sys.argv[1])
out = os.fdopen(1, "wb", buffering=0)
t0 = time.monotonic() + float(sys.argv[2])
for off in offsets:
    due = t0 + off
    wait_until(due, spin)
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


# both zenoh floor processes: a peer on loopback, no scouting, no shared memory
_ZPEER = r"""
import json, zenoh
def open_peer(**endpoints):
    c = zenoh.Config()
    for k, v in (("mode", '"peer"'), ("scouting/multicast/enabled", "false"),
                 ("transport/shared_memory/enabled", "false")):
        c.insert_json5(k, v)
    for kind, eps in endpoints.items():
        c.insert_json5(f"{kind}/endpoints", json.dumps(eps))
    return zenoh.open(c)
"""

_ZPUB = _WAIT_UNTIL + _ZPEER + r"""
import struct, sys
ep, spin, lead = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
sched = json.loads(sys.stdin.read())
s = open_peer(listen=[ep])
pub = s.declare_publisher("floor/x", congestion_control=zenoh.CongestionControl.BLOCK,
                          reliability=zenoh.Reliability.RELIABLE, express=True)
t_end = time.monotonic() + 20
while not pub.matching_status.matching and time.monotonic() < t_end:
    time.sleep(0.01)
t0 = time.monotonic() + lead
for i, (off, size) in enumerate(sched):
    due = t0 + off
    wait_until(due, spin)
    pub.put(struct.pack("<qd", i, due) + bytes(max(0, size - 16)))
time.sleep(0.5)
s.close()
"""

_ZSUB = _ZPEER + r"""
import struct, sys, threading, time
ep, n = sys.argv[1], int(sys.argv[2])
s = open_peer(connect=[ep], listen=["tcp/127.0.0.1:0"])
late = [None] * n
done = threading.Event()
count = [0]
def on(smp):
    t = time.monotonic()
    i, due = struct.unpack_from("<qd", smp.payload.to_bytes())
    late[i] = t - due
    count[0] += 1
    if count[0] >= n:
        done.set()
sub = s.declare_subscriber("floor/x", on)
print("ready", flush=True)
done.wait(float(sys.argv[3]))
print(json.dumps(late), flush=True)
s.close()
"""


class ZenohFloor:
    """Plain zenoh over this schedule: a message of ``sizes[i]`` bytes put at each of
    ``offsets_s`` (s, ascending; the first ``lead_s`` after both processes are up).
    ``result()`` waits for the end: how late each reached the subscriber (s, NaN if lost)."""

    def __init__(self, offsets_s: Sequence[float], sizes: Sequence[int], *, lead_s: float = 0.3):
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            ep = f"tcp/127.0.0.1:{sk.getsockname()[1]}"
        self.offsets = np.asarray(offsets_s, float)
        self._n = len(self.offsets)
        wait_s = float(self.offsets[-1]) + lead_s + 30.0 if self._n else 30.0
        self._pub = subprocess.Popen([sys.executable, "-c", _ZPUB, ep, str(SPIN_S), str(lead_s)],
                                     stdin=subprocess.PIPE, text=True)
        self._sub = subprocess.Popen([sys.executable, "-c", _ZSUB, ep, str(self._n), str(wait_s)],
                                     stdout=subprocess.PIPE, text=True)
        self._sub.stdout.readline()                       # "ready": subscribed
        self._pub.stdin.write(json.dumps([[float(o), int(z)] for o, z in zip(self.offsets, sizes)]))
        self._pub.stdin.close()

    def result(self, timeout_s: float = 120.0) -> np.ndarray:
        out, _ = self._sub.communicate(timeout=timeout_s)
        self._pub.wait(timeout_s)
        return np.array([np.nan if x is None else x for x in json.loads(out.splitlines()[-1])], float)


def jitter_ms(late_s: np.ndarray) -> np.ndarray:
    """|lateness − its median| in ms: a constant latency is not a timing error. A NaN (a
    message lost, as ``ZenohFloor`` reports it) is infinitely late; the median is that of
    the others."""
    e = np.asarray(late_s, float)
    lost = np.isnan(e)
    if lost.all():
        return np.full(e.shape, np.inf)
    return np.where(lost, np.inf, np.abs(e - np.median(e[~lost])) * 1e3)
