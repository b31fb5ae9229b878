"""Jitter checks: timing figures (a p99 in ms) that depend on how late this host wakes a
process, judged against the host's own floor measured alongside. A figure within its limit
passes whatever the floor (host noise only adds to it); one over its limit fails when the
floor is within the limit, and is skipped, with both figures in the reason, only when the
floor itself misses. Every check reached is counted; tests/conftest.py prints how many of
them were skipped at the end of the session. Call ``judge`` last: a skip ends the test, so
what does not depend on the host's timing must be asserted before it."""

from __future__ import annotations

import os
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class Check:
    test: str
    what: str
    measured_ms: float
    limit_ms: float
    floor_ms: float
    floor_limit_ms: float
    skipped: bool


CHECKS: list[Check] = []


def judge(what: str, measured_ms: float, limit_ms: float, floor_ms: float, *, floor: str,
          floor_limit_ms: float | None = None, detail: str = "") -> None:
    """Pass when ``measured_ms`` < ``limit_ms``; else fail when ``floor_ms`` (the host's own
    p99, ``floor`` says how it was measured) is below ``floor_limit_ms`` (default
    ``limit_ms``), skip when it is not."""
    floor_limit_ms = limit_ms if floor_limit_ms is None else floor_limit_ms
    skipped = measured_ms >= limit_ms and floor_ms >= floor_limit_ms
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0].rpartition("::")[2]
    CHECKS.append(Check(test, what, measured_ms, limit_ms, floor_ms, floor_limit_ms, skipped))
    figures = (f"{what} p99 {measured_ms:.1f} ms against {limit_ms:g} ms; this host's floor p99 "
               f"{floor_ms:.1f} ms against {floor_limit_ms:g} ms ({floor}){'; ' + detail if detail else ''}")
    if skipped:
        pytest.skip(f"{test}: jitter check only, all else judged; the host's own floor misses too: {figures}")
    assert measured_ms < limit_ms, f"{figures}: over the limit where the host's floor is not"


def summary() -> str | None:
    """'jitter checks skipped: N of M (...)', or None when no test reached one."""
    if not CHECKS:
        return None
    skipped = [c for c in CHECKS if c.skipped]
    floors = ", ".join(f"{c.floor_ms:.1f} of {c.floor_limit_ms:g}" for c in CHECKS)
    return f"jitter checks skipped: {len(skipped)} of {len(CHECKS)} (host floor p99 {floors} ms)"
