"""Exceptions that the stage entry points turn into one clear message (no traceback) for the user."""


class PointGSError(Exception):
    """Base class: an error the user can act on (bad input, bad configuration, incompatible artifact)."""


class InputError(PointGSError):
    """A user-given input file is missing, empty or malformed. The message names the file (and line)."""


class ConfigError(PointGSError):
    """A configuration key is unknown or has an invalid value. The message names the key."""


class ArtifactError(PointGSError):
    """An intermediate artifact is missing, from another stage, or of another schema version."""
