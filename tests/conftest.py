"""Session-wide rules of the suite: every xfail names the failure it expects, and the end
of the session says how many jitter checks (tests/jitter.py) the host's floor made skip."""

import jitter
import pytest


def pytest_collection_modifyitems(items) -> None:
    """An xfail without ``raises=`` counts any exception (a TypeError, a fixture's) as the
    expected failure: refused at collection."""
    for item in items:
        for mark in item.iter_markers("xfail"):
            if mark.kwargs.get("raises") is None:
                raise pytest.UsageError(f"{item.nodeid}: xfail without raises= (name the expected "
                                        f"failure, e.g. raises=AssertionError)")


def pytest_terminal_summary(terminalreporter) -> None:
    line = jitter.summary()
    if line is not None:
        terminalreporter.write_line(line)
