"""Error types that the command line maps to exit codes."""

from __future__ import annotations


class InputError(Exception):
    """Bad input from the user (a file, a flag, a dataset): the CLI exits 2 with this message.

    The message must be one line naming the file or flag and what was wrong with it.
    """
