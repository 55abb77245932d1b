"""Exceptions the CLI turns into messages and exit codes instead of tracebacks."""


class UserError(Exception):
    """Bad input (a recipe, file, flag or payload): message to stderr, exit code 2."""


class StageError(Exception):
    """A stage failed at run time for a reason the user should read: message to stderr, exit code 1."""
