"""Session-wide: how many jitter checks (tests/jitter.py) the host's floor made skip."""

import jitter


def pytest_terminal_summary(terminalreporter) -> None:
    line = jitter.summary()
    if line is not None:
        terminalreporter.write_line(line)
