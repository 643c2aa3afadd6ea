"""Errors that reach the user as one line.

`InputError` is bad input (a file, a flag, a config value): the CLI prints its message and exits 2.
Anything else escaping a command is an internal error: exit 1.
"""

from __future__ import annotations

__all__ = ["InputError", "EXIT_OK", "EXIT_INTERNAL", "EXIT_INPUT", "EXIT_SOME_FAILED"]

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_INPUT = 2
# `pipeline batch`: every take was attempted but at least one failed.
EXIT_SOME_FAILED = 3


class InputError(Exception):
    """Bad user input. The message is one line and names the file or value and the problem."""

    def __init__(self, message: str):
        # Keep the promise of a single line even when the cause spans several.
        super().__init__(" ".join(str(message).split()))
