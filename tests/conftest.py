from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from flightsvc.paths import data_root

# Property tests draw the same examples on every run (the project's "randomness is seeded" rule),
# so CI cannot go red on a draw nobody can replay. HYPOTHESIS_PROFILE=explore draws new ones
# locally; pin what it finds with @example.
settings.register_profile("seeded", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "seeded"))


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The shared real data directory (``$FLIGHTSVC_DATA``); skips the test when absent."""
    root = data_root() / "real"
    if not root.is_dir():
        pytest.skip(f"real data not found at {root} (set FLIGHTSVC_DATA)")
    return root
