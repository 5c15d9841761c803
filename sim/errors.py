"""Errors in user-supplied maps (text pictures, map files)."""


class MapError(ValueError):
    """A map that cannot be used, explained in one line naming the source and the problem."""
