"""The one error type that the command line turns into a single line.

Library code raises :class:`InputError` (a ``ValueError``) for bad input that a
user can fix: a file, a key or a value that is wrong. The message names the
thing and says what is wrong, in one line.
"""
from __future__ import annotations


class InputError(ValueError):
    """Bad user input: a file, a scene key or an argument that cannot be used."""
