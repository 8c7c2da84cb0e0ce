"""Keep the calling thread's alternate signal stack across OpenVINO calls.

Why: OpenVINO's CPU plugin (2026.x) installs an alternate signal stack of its own on the calling
thread whenever a ``Core`` creates its CPU plugin, and at the compiled model's destruction puts
back the stack it saved then. With two or more plugins alive at once (two predictors, NNCF's own
``Core`` while quantising) the puts-back are not in reverse order, so the thread can be left with a
freed buffer as its alternate stack (measured: 11,568 bytes at an address no longer mapped). Every
later signal whose handler asks for the alternate stack — all of Python's handlers do
(``SA_ONSTACK``): torch's DataLoader SIGCHLD handler on each child exit, SIGINT — then writes its
frame into that memory, and the interpreter crashes later in unrelated code.

``keep_signal_stack()`` reads the thread's alternate stack on entry and sets it back on exit. Linux
only (glibc's ``stack_t`` layout); elsewhere it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import sys


class _StackT(ctypes.Structure):  # glibc's stack_t
    _fields_ = [("ss_sp", ctypes.c_void_p), ("ss_flags", ctypes.c_int), ("ss_size", ctypes.c_size_t)]


_libc = None


def _sigaltstack():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
        _libc.sigaltstack.argtypes = [ctypes.POINTER(_StackT), ctypes.POINTER(_StackT)]
        _libc.sigaltstack.restype = ctypes.c_int
    return _libc.sigaltstack


def current_signal_stack() -> tuple[int, int, int] | None:
    """(address, size, flags) of the calling thread's alternate signal stack; None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    st = _StackT()
    if _sigaltstack()(None, ctypes.byref(st)) != 0:
        return None
    return int(st.ss_sp or 0), int(st.ss_size), int(st.ss_flags)


@contextlib.contextmanager
def keep_signal_stack():
    """The calling thread's alternate signal stack as it was on entry, also after an exception."""
    if not sys.platform.startswith("linux"):
        yield
        return
    sigaltstack = _sigaltstack()
    saved = _StackT()
    ok = sigaltstack(None, ctypes.byref(saved)) == 0
    try:
        yield
    finally:
        if ok:
            now = _StackT()
            sigaltstack(None, ctypes.byref(now))
            # never while running on the alternate stack (it cannot be changed then)
            if (now.ss_sp, now.ss_size, now.ss_flags) != (saved.ss_sp, saved.ss_size, saved.ss_flags) and not now.ss_flags & 1:
                restore = _StackT(saved.ss_sp, saved.ss_flags & 2, saved.ss_size)  # SS_DISABLE kept, SS_ONSTACK dropped
                sigaltstack(ctypes.byref(restore), None)
