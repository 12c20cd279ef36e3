"""The error every layer raises for bad input; it lives in the lowest layer so that schemas need no stage code."""


class InputError(ValueError):
    """Bad input data or configuration; the message names the file, line or field."""
