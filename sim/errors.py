"""The project's one exception root and its specific kinds.

Every error a user can cause (a bad file, a bad option, a corrupt model) is a `QuadfdiError`
subclass whose message is a single line naming what is wrong; the CLI prints it and exits 2.
"""


class QuadfdiError(Exception):
    """Root of every error quadfdi raises on purpose."""


class ScenarioError(QuadfdiError, ValueError):
    """A flight description (JSON file or CLI flags) is malformed or out of range."""
