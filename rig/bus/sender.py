"""Putting without being held up: the sender thread and the GIL hand-off."""

from __future__ import annotations

import collections
import sys
import threading
import time
from collections.abc import Callable

import zenoh


class Sender:
    """Puts on a thread of its own, so that a put that blocks (a stalled link whose queue
    is full: zenoh holds a BLOCK put until there is room or the link closes) never holds up
    a paced caller. ``send`` hands a batch of (publisher, payload) and waits up to ``wait_s``
    for it to leave (so that, normally, the caller's next computation does not compete with
    the puts for the GIL); batches handed meanwhile queue behind it, and once the oldest one has
    waited ``hold_s`` new ones are refused (``send`` returns False, the caller counts them)."""

    def __init__(self, *, wait_s: float, hold_s: float, clock: Callable[[], float] = time.monotonic,
                 attachment: bytes | None = None):
        self.wait_s, self.hold_s, self._clock = wait_s, hold_s, clock
        self.attachment = attachment          # on every put: who sent it (wire.source_mark)
        self._queue: collections.deque = collections.deque()      # (handed at, batch)
        self._cv = threading.Condition()
        self._handed = self._done = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="bus-sender", daemon=True)
        self._thread.start()

    def stuck_s(self) -> float:
        """How long the oldest batch not yet sent has waited (0 when none waits)."""
        with self._cv:
            return self._clock() - self._queue[0][0] if self._queue else 0.0

    def send(self, batch: list) -> bool:
        """Hand ``batch``; False when refused (the link took nothing for ``hold_s``)."""
        with self._cv:
            now = self._clock()
            if self._queue and now - self._queue[0][0] > self.hold_s:
                return False
            self._queue.append((now, batch))
            self._handed += 1
            mine = self._handed
            self._cv.notify_all()
            if len(self._queue) == 1:         # behind a stuck batch, waiting would only cost the pace
                self._cv.wait_for(lambda: self._done >= mine, self.wait_s)
        return True

    def flush(self, timeout_s: float) -> bool:
        """Wait until everything handed has left (up to ``timeout_s``); True when it has."""
        with self._cv:
            return self._cv.wait_for(lambda: self._done >= self._handed, timeout_s)

    def close(self, timeout_s: float = 1.0) -> None:
        """Send what is queued (up to ``timeout_s``), then stop the thread (never waits
        longer: a put stuck in a stalled link is left to zenoh)."""
        self.flush(timeout_s)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(0.1)

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._queue or self._closed)
                if not self._queue:
                    return
                _, batch = self._queue[0]
            att = {} if self.attachment is None else {"attachment": self.attachment}
            for pub, payload in batch:
                try:
                    pub.put(payload, **att)
                except zenoh.ZError:
                    pass                      # undeclared or closed meanwhile: nowhere to go
            with self._cv:
                self._queue.popleft()
                self._done += 1
                self._cv.notify_all()


# Python hands the GIL to a waiting thread every 5 ms by default; zenoh's callback thread
# (stamping a message's arrival) and a paced sender (due now) waited that long behind a
# decoding or computing thread: the 1x replay's p99 was 6-11 ms on a loaded machine (3 of 4
# runs), 0 of 6 at 0.5 ms.
GIL_SWITCH_S = 0.0005


def quick_gil_handoff(interval_s: float = GIL_SWITCH_S) -> Callable[[], None]:
    """Shorten the interpreter's GIL switch interval to ``interval_s`` (never lengthen it);
    returns the function that restores it (call it in a ``finally``)."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(min(before, interval_s))
    return lambda: sys.setswitchinterval(before)
