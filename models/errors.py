"""Errors of the model stage: data that cannot identify or train a model, and model files that
cannot be trusted. Both are QuadfdiError, so the CLI prints one line and exits 2."""

from quadfdi.core.errors import QuadfdiError


class DataError(QuadfdiError, ValueError):
    """Telemetry that cannot feed a model (inputs missing, too slow, constant or too short)."""


class ModelFileError(QuadfdiError, ValueError):
    """A model directory that is missing, corrupt, tampered with or of another version."""
