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


# Tests marked ``isolated`` run in a fresh interpreter: after OpenVINO float32 and int8 builds in one
# process, a later child-process exit under a Python SIGCHLD handler (torch's DataLoader installs
# one) crashes the process (a segmentation fault in unrelated code; see depth/openvino_backend.py). The parent runs the test's node id with pytest in a child and reports
# the child's result; the child, seeing SCVO_TEST_ISOLATED, runs the test itself.
_ISOLATED_ENV = "SCVO_TEST_ISOLATED"


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if pyfuncitem.get_closest_marker("isolated") is None or os.environ.get(_ISOLATED_ENV):
        return None
    import subprocess
    import sys

    # the child's temporary folders under this run's, so its numbered ones do not rotate this run's out
    basetemp = pyfuncitem.config._tmp_path_factory.mktemp("isolated")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "--basetemp", str(basetemp),
           pyfuncitem.nodeid]
    proc = subprocess.run(cmd, cwd=pyfuncitem.config.rootpath, env={**os.environ, _ISOLATED_ENV: "1"},
                          capture_output=True, text=True, timeout=900)
    if proc.returncode == 5:  # nothing collected: the node id did not resolve in the child
        pytest.fail(f"isolated run collected nothing for {pyfuncitem.nodeid}:\n{proc.stdout[-2000:]}")
    if proc.returncode != 0:
        pytest.fail(f"isolated run of {pyfuncitem.nodeid} failed (exit {proc.returncode}):\n"
                    f"{proc.stdout[-6000:]}\n{proc.stderr[-2000:]}", pytrace=False)
    if " skipped" in proc.stdout and " passed" not in proc.stdout:
        pytest.skip(f"skipped in the isolated run: {proc.stdout.strip().splitlines()[-1]}")
    return True
