"""DDP on CPU: two gloo processes under torchrun with batch B each must train like one process with
batch 2B (the reported loss per step within float tolerance), and DistributedBatchNorm2d must equal
one BatchNorm over the whole batch."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from training.distributed import DistEnv, env_from_torchrun
from training.metrics_log import read_metrics

REPO = Path(__file__).resolve().parents[2]


def _torchrun(args: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *args]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    return proc


def test_env_from_torchrun():
    assert env_from_torchrun({}) == DistEnv()
    env = env_from_torchrun({"WORLD_SIZE": "4", "RANK": "2", "LOCAL_RANK": "0"})
    assert (env.rank, env.world_size, env.local_rank, env.distributed, env.is_main) == (2, 4, 0, True, False)
    with pytest.raises(ValueError, match="bad torchrun environment"):
        env_from_torchrun({"WORLD_SIZE": "2", "RANK": "2"})


def test_distributed_batchnorm_equals_global_batchnorm(tmp_path):
    out = tmp_path / "ok.txt"
    _torchrun([str(REPO / "tests" / "training" / "dist_bn_worker.py"), str(out)], timeout=120)
    assert out.read_text().startswith("OK torch_syncbn_refuses_cpu=True")


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_ddp") / "seq"
    generate_sequence(out, SynthConfig(frames=10, width=96, height=80, movers=2, seed=4), progress=False)
    return out


def test_two_processes_match_one_with_double_batch(synth_dir, tmp_path):
    from scvo.cli import main

    common = [
        "--data", str(synth_dir), "--size", "64x64", "--iterations", "3", "--mode", "v3",
        "--pseudo-depth", "synthetic", "--compute-pseudo-depth", "--workers", "0", "--device", "cpu",
        "--val-split", "none", "--log-every", "1", "--checkpoint-every", "3", "--cache-dir", str(tmp_path / "cache"),
        "--set", "data.static_filter.measure=none", "--set", "loss.ern_num_anchors=500", "--quiet",
    ]
    assert main(["train", "--out", str(tmp_path / "single"), "--batch-size", "2", *common]) == 0
    _torchrun(["-m", "scvo", "train", "--out", str(tmp_path / "ddp"), "--batch-size", "1", *common])

    single = [r for r in read_metrics(tmp_path / "single" / "metrics.csv") if r["split"] == "train"]
    ddp = [r for r in read_metrics(tmp_path / "ddp" / "metrics.csv") if r["split"] == "train"]
    assert [r["iteration"] for r in single] == [r["iteration"] for r in ddp] == [1, 2, 3]
    # BatchNorm sums in another order differ by float rounding (~1e-7); discrete per-pixel choices
    # (auto-mask, minimum reprojection, the M_s ranking of DRR) turn that into a pixel or two: 1e-4
    for a, b in zip(single, ddp):
        assert b["total"] == pytest.approx(a["total"], rel=2e-4), (a["iteration"], a["total"], b["total"])
        for term in ("photo", "geometry", "normal", "ranking", "relative_normal"):
            assert b[term] == pytest.approx(a[term], rel=1e-3, abs=1e-7), (a["iteration"], term, a[term], b[term])
    # rank 0 alone wrote the run's files, and the checkpoint is a normal one
    from depth.checkpoint import load_checkpoint

    ckpt = load_checkpoint(tmp_path / "ddp" / "last.ckpt")
    assert ckpt.extra["world_size"] == 2 and ckpt.extra["iteration"] == 3
    assert sorted(p.name for p in (tmp_path / "ddp").iterdir()) == ["config.yaml", "last.ckpt", "metrics.csv", "model.ckpt"]
