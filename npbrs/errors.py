"""User-facing errors: every problem with what a user gave npbrs is one of these, with a message that
names the file, the variable and the problem. The command line prints the message, never a traceback."""

__all__ = ["NpbrsError", "InputError", "ConfigError", "NumericalError"]


class NpbrsError(Exception):
    """Base class of the errors npbrs reports to users as plain messages."""


class InputError(NpbrsError, ValueError):
    """Bad input data: a file, a variable, a shape or a value that cannot be used."""


class ConfigError(NpbrsError, ValueError):
    """A bad option, flag or configuration value."""


class NumericalError(NpbrsError, ArithmeticError):
    """A computation that went non-finite (NaN or infinite) in a way the run cannot recover from."""
