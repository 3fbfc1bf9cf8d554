"""Errors that the CLI reports as one line instead of a traceback."""


class UsageError(Exception):
    """Bad input from the user: `tract` prints the message on one line and exits with status 2."""
