"""What several test files share: where the shared gait data sit."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def data_dir(sub: str) -> Path:
    """``../shared/data/<sub>``; skip where it is absent, or fail with CPGJAX_REQUIRE_DATA=1."""
    path = DATA / sub
    if not path.is_dir():
        reason = f"gait data folder {path} not found (the shared data sit beside the repository)"
        if os.environ.get("CPGJAX_REQUIRE_DATA") == "1":
            pytest.fail(reason + "; CPGJAX_REQUIRE_DATA=1 requires it")
        pytest.skip(reason)
    return path
