"""Errors that ``cdpr-dq`` subcommands raise to stop with a one-line reason."""


class CliError(Exception):
    """
    A user-facing failure: ``cdpr-dq`` prints ``cdpr-dq: error: <message>`` and exits 2.

    Raise it with a message that names what is wrong (the file, option or value) and, where it
    helps, what would be accepted instead.
    """
