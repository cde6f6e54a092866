"""Regenerate the golden files under tests/data/ from the current code: python tests/data/regenerate.py

Review the diff before committing: a golden file changes only when the behaviour meant to change.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from test_cli import GOLDEN, golden_summary  # noqa: E402

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        GOLDEN.write_text(json.dumps(golden_summary(Path(tmp)), indent=2) + "\n")
    print(f"wrote {GOLDEN}")
