"""Real recordings from other public projects, read where they are (`../shared/data` beside the
clone; never copied into the repository). A test that needs one skips, with the reason, when it
is absent, so a bare clone passes the rest."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def shared_file(relative: str) -> Path:
    """`../shared/data/<relative>`, or skip the calling test (or fixture) saying it is absent."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"real data absent (a bare clone): {path}")
    return path
