"""The project's one exception root and its specific kinds.

Every error a user can cause (a bad file, a bad option, a corrupt model) is a `QuadfdiError`
subclass whose message is a single line naming what is wrong; the CLI prints it and exits 2.
"""


def unreadable(path: object, exc: OSError, expected: str) -> str:
    """The one-line reason a file could not be read: missing, a folder where `expected` (e.g.
    "an MCAP file") was wanted, or the operating system's own word."""
    if isinstance(exc, FileNotFoundError):
        return f"{path}: no such file"
    if isinstance(exc, IsADirectoryError):
        return f"{path}: is a folder, not {expected}"
    return f"{path}: cannot read: {exc.strerror or exc}"


class QuadfdiError(Exception):
    """Root of every error quadfdi raises on purpose."""


class ScenarioError(QuadfdiError, ValueError):
    """A flight description (JSON file or CLI flags) is malformed or out of range."""
