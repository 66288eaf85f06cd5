"""Errors that a user caused and can act on: the CLI prints them as one line, the API as JSON."""


class UserError(Exception):
    """A mistake in what the user asked for (bad path, unknown name, malformed input)."""
