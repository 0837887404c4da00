"""Errors that are the user's to fix.

The CLI prints a :class:`UserError` as one line (``radiosity: <message>``) and
exits with status 2, without a traceback (``--debug`` shows it).  The message
names the file, key, path or value at fault.
"""


class UserError(Exception):
    """A problem with the user's input or environment, reported in one line."""
