"""Where the shared real-data samples live, and a skip when they are absent (a fresh clone)."""

from __future__ import annotations

from pathlib import Path

import pytest

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


def real_path(*parts: str) -> Path:
    """``shared/data/real/<parts>``; skips the test when it is not there."""
    p = REAL.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real-data sample {p} is absent (shared/data/real is not checked out)")
    return p
