"""The one exception type that the command line turns into a one-line message."""


class FocalstackError(ValueError):
    """Bad input or an impossible request, described in one line.

    The CLI prints ``str(error)`` on stderr and exits with status 2; library
    callers can catch it as a :class:`ValueError`.
    """
