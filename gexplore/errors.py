"""The error every bad config value raises, named here so that every layer can raise it."""

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """A config value is missing, of the wrong type, or out of its allowed range."""
