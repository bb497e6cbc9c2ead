"""User-facing errors: one line naming the field or file and the fix; the CLI exits with code 2."""


class UserError(Exception):
    """Bad input from the user (study file, CLI option, data file). Message is one line."""

    exit_code = 2
