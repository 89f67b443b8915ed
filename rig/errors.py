"""User-facing error base: anything raised as UserError ends the CLI with exit 2 and no traceback."""


class UserError(Exception):
    """Bad usage, bad config or bad input file: the message says what and where."""

    exit_code = 2


class RuntimeFault(Exception):
    """A fault at run time after the safe state was reached: exit 1."""

    exit_code = 1
