"""Replay scheduling, pure: messages in log order with the wall-clock time each is due.

No bus and no sleeping here. ``Player`` takes a function that returns the log's messages
(again, for ``--loop``) and a clock, and answers two questions for the process loop
(``replay.replayer``): when is the next message due (``next_due``), and which is it
(``pop``). Pause, resume, step and rate changes re-anchor the time base, so a message
keeps its place relative to its neighbours whatever happens in between.

Original timing: a message is due ``(log_time − window start) / rate`` after the replay
started, where the window starts at ``start_s`` seconds into the log (t = 0 is the log
time of the log's first message). ``max_speed``: every message is due at once, the
publishers' back-pressure sets the pace.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from replay.mcapfile import LogMessage

RATE_MIN, RATE_MAX = 0.1, 100.0


@dataclass(frozen=True)
class PlayOptions:
    """``rig replay`` options; names mirror ``rig record`` (``keys``) where both have one."""
    rate: float = 1.0                 # log seconds per wall-clock second
    max_speed: bool = False           # --max: as fast as the consumers take
    start_s: float = 0.0              # seconds into the log
    end_s: float | None = None        # seconds into the log (exclusive); None: to the end
    loop: bool = False
    keys: str | None = None           # key expression: only topics it includes

    def __post_init__(self):
        if not (math.isfinite(self.rate) and RATE_MIN <= self.rate <= RATE_MAX):
            raise ValueError(f"--rate must be in {RATE_MIN:g}..{RATE_MAX:g} (got {self.rate})")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ValueError(f"--start must be >= 0 s (got {self.start_s})")
        if self.end_s is not None:
            if not (math.isfinite(self.end_s) and self.end_s > 0):
                raise ValueError(f"--end must be > 0 s (got {self.end_s})")
            if self.end_s <= self.start_s:
                raise ValueError(f"--start ({self.start_s:g} s) must come before --end ({self.end_s:g} s)")


class Player:
    """The replay's clock. ``clock()`` returns seconds (monotonic); ``t0_ns`` is the log
    time of position 0 (the log's first message)."""

    def __init__(self, messages: Callable[[], Iterator[LogMessage]], *, t0_ns: int,
                 start_s: float = 0.0, rate: float = 1.0, max_speed: bool = False,
                 loop: bool = False, clock: Callable[[], float] = time.monotonic):
        self._messages = messages
        self.t0_ns, self.start_s = t0_ns, start_s
        self.rate, self.max_speed, self.loop = rate, max_speed, loop
        self.clock = clock
        self.paused = False
        self.passes = 0                    # completed passes over the window (--loop)
        self.released = 0                  # messages popped
        self._steps = 0                    # messages allowed out while paused ...
        self._step_due = 0.0               # ... due since this clock time
        self._it = iter(messages())
        self._next: LogMessage | None = next(self._it, None)
        self._empty = self._next is None
        self._last_pos: float | None = None   # position of the last message popped
        self._wall0: float | None = None      # anchor: wall time ...
        self._pos0 = start_s                  # ... at which the log stood at this position
        self._pause_pos = start_s

    # ------------------------------------------------------------------ time base
    def _pos(self, m: LogMessage) -> float:
        return (m.log_ns - self.t0_ns) / 1e9

    def start(self) -> None:
        """The first message's wait starts now (call once the consumers are there)."""
        self._wall0 = self.clock()

    @property
    def started(self) -> bool:
        return self._wall0 is not None

    @property
    def finished(self) -> bool:
        return self._next is None

    def close(self) -> None:
        """Stop reading the log (closes the messages' iterator when it is a generator)."""
        close = getattr(self._it, "close", None)
        if close is not None:
            close()
        self._next = None

    def peek(self) -> LogMessage | None:
        """The next message, without taking it."""
        return self._next

    def due(self, m: LogMessage) -> float:
        """Wall time (clock seconds) at which ``m`` is due while playing."""
        if self._wall0 is None:
            raise RuntimeError("Player.start() was not called")
        return self._wall0 + (self._pos(m) - self._pos0) / self.rate

    @property
    def position_s(self) -> float:
        """Where the replay stands, in seconds into the log: the clock's position while
        playing (never past the next message), the held one while paused."""
        if self.paused or self._wall0 is None:
            return self._pause_pos
        if self.max_speed or self._next is None:
            return self._last_pos if self._last_pos is not None else self.start_s
        pos = self._pos0 + (self.clock() - self._wall0) * self.rate
        if self._next is not None:
            pos = min(pos, self._pos(self._next))
        return max(pos, self._last_pos) if self._last_pos is not None else pos

    def _reanchor(self) -> None:
        self._pos0 = self.position_s
        self._wall0 = self.clock()

    # ------------------------------------------------------------------ controls
    def pause(self) -> None:
        if not self.paused and self._wall0 is not None:
            self._pause_pos = self.position_s
            self.paused = True

    def resume(self) -> None:
        if self.paused:
            self.paused = False
            self._steps = 0
            self._pos0 = self._pause_pos
            self._wall0 = self.clock()

    def toggle(self) -> None:
        self.resume() if self.paused else self.pause()

    def step(self, n: int = 1) -> None:
        """While paused: let the next ``n`` messages out now (ignored while playing)."""
        if self.paused:
            self._steps += max(0, int(n))
            self._step_due = self.clock()

    def set_rate(self, rate: float) -> None:
        if not (math.isfinite(rate) and RATE_MIN <= rate <= RATE_MAX):
            raise ValueError(f"rate must be in {RATE_MIN:g}..{RATE_MAX:g} (got {rate})")
        if self._wall0 is not None and not self.paused:
            self._reanchor()
        self.rate = rate

    # ------------------------------------------------------------------ messages
    def next_due(self) -> float | None:
        """Clock time the next message is due; ``inf`` while paused with no step pending;
        None when the replay is over."""
        if self._next is None:
            return None
        if self.paused:
            return self._step_due if self._steps else math.inf
        if self.max_speed:
            return self._wall0 if self._wall0 is not None else self.clock()
        return self.due(self._next)

    def pop(self) -> LogMessage:
        """The next message (the caller publishes it, when it is due)."""
        m = self._next
        if m is None:
            raise StopIteration
        pos = self._pos(m)
        self._last_pos = pos
        self.released += 1
        if self.paused:
            self._steps = max(0, self._steps - 1)
            self._pause_pos = pos
        self._next = next(self._it, None)
        if self._next is None and self.loop and not self._empty:
            self._next_pass(m)
        return m

    def _next_pass(self, last: LogMessage) -> None:
        """Start the window again; its first message is due right after the last one."""
        self.passes += 1
        self._it = iter(self._messages())
        self._next = next(self._it, None)
        if self._next is None:
            return
        first = self._pos(self._next)
        if self._wall0 is not None and not self.paused:
            self._wall0 = self.due(last)
        self._pos0 = first
        self._pause_pos = first
        self._last_pos = None


def control(player: Player, command: str) -> str:
    """Apply one control command (keyboard or ``rig/<id>/control/replay``): ``pause``,
    ``resume``, ``toggle``, ``step`` / ``step=N``, ``rate=X``, ``faster`` / ``slower``
    (×2, ÷2), ``quit``. Returns what happened, in words; ValueError for anything else."""
    cmd, _, arg = command.strip().lower().partition("=")
    cmd, arg = cmd.strip(), arg.strip()
    if cmd == "pause":
        player.pause()
        return f"paused at {player.position_s:.3f} s"
    if cmd == "resume":
        player.resume()
        return f"resumed at {player.position_s:.3f} s"
    if cmd == "toggle":
        return control(player, "resume" if player.paused else "pause")
    if cmd == "step":
        try:
            n = int(arg) if arg else 1
        except ValueError:
            raise ValueError(f"step=N needs a whole number (got '{arg}')") from None
        if not player.paused:
            return "step ignored while playing (pause first)"
        player.step(n)
        return f"step {n}"
    if cmd in ("rate", "faster", "slower"):
        if cmd == "rate":
            try:
                rate = float(arg)
            except ValueError:
                raise ValueError(f"rate=X needs a number (got '{arg}')") from None
        else:
            rate = min(RATE_MAX, max(RATE_MIN, player.rate * (2.0 if cmd == "faster" else 0.5)))
        if player.max_speed:
            return "rate ignored with --max"
        player.set_rate(rate)
        return f"rate {player.rate:g}"
    if cmd in ("quit", "stop"):
        return "quit"
    raise ValueError(f"unknown command '{command.strip()}' (pause, resume, step, rate=X, quit)")
