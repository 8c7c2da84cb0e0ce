"""Shared fixtures. Real data is read in place from ../shared/data (override with SCVO_SHARED_DATA)."""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# OpenMP threads (Open3D's libgomp) spin-wait by default; on this shared 2-core machine that made
# Open3D TSDF integration and ray casting ~20x slower under load. Must be set before libgomp loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (set SCVO_SHARED_DATA)")
    return SHARED_DATA
