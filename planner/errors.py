"""Errors caused by the user's input. The CLI prints them as one line and exits with code 2."""


class UserError(Exception):
    """A mistake in the user's input: a file, a field, a value.

    Build the message with :func:`user_error` so every such error names what it must name.
    """


def user_error(source: str, field: str, problem: str) -> UserError:
    """``UserError("missions/a.yaml: safety.max_alt_m: must be > 0, got -3")``."""
    return UserError(f"{source}: {field}: {problem}")
