"""Fixtures of the bad-input matrix (tests/cli/test_bad_inputs.py), made once per session:

- ``audit_seq``: ``scvo synth s --frames 40 --size 160x120 --movers 1`` (the audit's sequence);
- ``audit_ckpt``: a 2-iteration SC-Depth V1 checkpoint trained by ``scvo train`` on it (64x64);
- ``audit_ckpt2``: the same weights saved again as another checkpoint file (another sha256).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess

import pytest


@pytest.fixture
def tmpfs(tmp_path):
    """``with tmpfs("400m") as folder:`` a small tmpfs mounted for the test (a full disk on demand);
    skips where that is not allowed (not root, no mount, a container that refuses it)."""

    @contextlib.contextmanager
    def mount(size: str):
        mnt = tmp_path / f"tmpfs-{size}"
        mnt.mkdir()
        if not shutil.which("mount") or os.geteuid() != 0:
            pytest.skip("needs root to mount a small tmpfs")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.decode().strip() or r.returncode}")
        try:
            yield mnt
        finally:
            subprocess.run(["umount", str(mnt)], capture_output=True)

    return mount


@pytest.fixture(scope="session")
def audit_root(tmp_path_factory):
    return tmp_path_factory.mktemp("audit")


@pytest.fixture(scope="session")
def audit_seq(audit_root):
    from sequences.synth import SynthConfig, generate_sequence

    out = audit_root / "s"
    generate_sequence(out, SynthConfig(frames=40, width=160, height=120, movers=1), progress=False)
    return out


@pytest.fixture(scope="session")
def audit_ckpt(audit_root, audit_seq):
    from scvo.cli import main

    run = audit_root / "v1"
    rc = main(["train", "--data", str(audit_seq), "--out", str(run), "--mode", "v1", "--iterations", "2",
               "--size", "64x64", "--batch-size", "2", "--workers", "0", "--device", "cpu", "--threads", "1",
               "--val-split", "none", "--cache-dir", str(audit_root / "frames"),
               "--set", "data.static_filter.measure=none", "--set", "optim.val_every=0", "--quiet"])
    assert rc == 0
    return run / "last.ckpt"


@pytest.fixture(scope="session")
def audit_ckpt2(audit_root, audit_ckpt):
    from depth.checkpoint import load_checkpoint, save_checkpoint

    ck = load_checkpoint(audit_ckpt)
    return save_checkpoint(audit_root / "other.ckpt", ck.depth_net, ck.pose_net, metadata={"note": "another model"})
