"""The one kind of error a user is told about in one line: bad input (a file, a flag, a
config key, a bus that cannot be joined as asked). The CLI prints its message and exits 2;
anything else that escapes is an internal error."""

from __future__ import annotations

from sim.errors import ModelInputError


class InputError(ValueError):
    """Bad input, its message one line naming the key, field, flag or file. A ValueError,
    so that code that checks values and callers that catch ValueError keep working."""


class UsageError(InputError):
    """A bad command-line value."""


def input_message(e: BaseException) -> str | None:
    """The one line to tell the user when ``e`` is bad input (an InputError, or the physics'
    ModelInputError: sim/ sits below rig and has its own), else None: whitespace folded."""
    if isinstance(e, (InputError, ModelInputError)):
        return " ".join(str(e).split())
    return None
