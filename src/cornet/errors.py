"""The base of cornet's own errors: the command line prints their message, not a trace."""


class CornetError(Exception):
    """A problem with the user's input or environment, explained in the message."""
