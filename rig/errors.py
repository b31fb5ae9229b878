"""The one kind of error a user is told about in one line: bad input (a file, a flag, a
config key, a bus that cannot be joined as asked). The CLI prints its message and exits 2;
anything else that escapes is an internal error."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input, its message one line naming the key, field, flag or file. A ValueError,
    so that code that checks values and callers that catch ValueError keep working."""


class UsageError(InputError):
    """A bad command-line value."""


# sim/ sits below rig and does not import it: it marks its bad-input ValueErrors (a config
# the model cannot build, a run that diverges) with this prefix instead
SIM_MARK = "input:"


def input_message(e: BaseException) -> str | None:
    """The one line to tell the user when ``e`` is bad input (an InputError, or a ValueError
    that sim/ marked), else None: whitespace folded, sim's mark taken off."""
    if isinstance(e, InputError):
        return " ".join(str(e).split())
    if isinstance(e, ValueError) and str(e).startswith(SIM_MARK):
        return " ".join(str(e)[len(SIM_MARK):].split())
    return None
