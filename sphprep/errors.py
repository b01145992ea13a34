"""The one exception type sphprep raises for bad input; the CLI turns it into a one-line message."""


class SphprepError(Exception):
    """A refusal: the message says what is wrong and what to do about it."""
