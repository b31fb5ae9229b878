"""The physics' kind of bad input: a configuration the model cannot build, a run that
leaves the model's bounds. sim/ does not import rig; rig's CLI reports these in one line
with exit 2, as it does its own InputError."""

from __future__ import annotations


class ModelInputError(ValueError):
    """Bad input to the model, its message one line naming the key or file."""
