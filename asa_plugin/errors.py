"""The one base class of every user-facing error.

An :class:`AsaError` is a problem of the input (a spec, an experiment file, a trajectory file,
a plugin, an adapter that breaks a contract), not a bug: its message says what is wrong, where,
and how to fix it. ``asa`` prints it without a traceback and exits with status 2.
"""

from __future__ import annotations


class AsaError(Exception):
    """A user-facing error; the message names the file/field/member and suggests the fix.

    ``problems``: one line per problem, printed as they are (``file:LINE path: message``); empty
    when the message is one problem, printed after ``asa COMMAND: error:``.
    """

    problems: list[str] | tuple[str, ...] = ()
