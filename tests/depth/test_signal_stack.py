"""depth.signal_stack: the calling thread's alternate signal stack survives OpenVINO's CPU plugin,
which swaps it on every plugin it creates and puts back a stale one when compiled models are
released out of order (a freed buffer: later Python signal handlers then corrupt memory)."""

from __future__ import annotations

import ctypes
import gc
import sys

import pytest
import torch

from depth.signal_stack import _StackT, _sigaltstack, current_signal_stack, keep_signal_stack

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's sigaltstack")


@linux_only
def test_keep_signal_stack_puts_back_what_was_there():
    before = current_signal_stack()
    buffer = ctypes.create_string_buffer(1 << 16)  # alive until the end of the test
    with keep_signal_stack():
        other = _StackT(ctypes.addressof(buffer), 0, len(buffer))
        assert _sigaltstack()(ctypes.byref(other), None) == 0
        assert current_signal_stack()[:2] == (ctypes.addressof(buffer), len(buffer))
    assert current_signal_stack() == before


@linux_only
def test_keep_signal_stack_also_after_an_exception():
    before = current_signal_stack()
    buffer = ctypes.create_string_buffer(1 << 16)
    with pytest.raises(RuntimeError), keep_signal_stack():
        _sigaltstack()(ctypes.byref(_StackT(ctypes.addressof(buffer), 0, len(buffer))), None)
        raise RuntimeError("inside")
    assert current_signal_stack() == before


@linux_only
def test_two_openvino_predictors_released_in_creation_order_leave_the_signal_stack_as_it_was():
    pytest.importorskip("openvino")
    from depth import ModelConfig
    from depth.depth_net import DepthNet
    from depth.openvino_backend import OpenVinoNets
    from depth.pose_net import PoseNet

    torch.manual_seed(0)
    cfg = ModelConfig(width=96, height=64, num_scales=1)
    nets = (DepthNet(cfg).eval(), PoseNet(cfg).eval())
    before = current_signal_stack()
    a, b = OpenVinoNets(*nets, threads=1), OpenVinoNets(*nets, threads=1)
    a.close()  # not the reverse order of making: without the guard the thread keeps a's freed stack
    b.close()
    del a, b
    gc.collect()
    assert current_signal_stack() == before
