"""The one exception type for bad input."""


class ReconError(ValueError):
    """Bad input: a one-line message that names the problem (the CLI prints it and exits with 2)."""
