"""Exceptions raised at SpaceDex's boundaries, each naming the bad input and what was expected."""


class SpaceDexError(Exception):
    """Base class for every error SpaceDex raises on purpose."""


class ConfigError(SpaceDexError, ValueError):
    """A configuration value, key or preset is invalid."""


class InputError(SpaceDexError, ValueError):
    """An argument passed at runtime (action, option, file) is invalid."""
