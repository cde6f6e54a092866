"""The simulator's own error: a flight description that cannot be flown."""

from quadfdi.core.errors import QuadfdiError


class ScenarioError(QuadfdiError, ValueError):
    """A flight description (JSON file or CLI flags) is malformed or out of range."""
