"""Ctrl-C or SIGTERM during a run: stop at the next frame boundary (the state stays consistent) and
still write every output; a second signal interrupts at once.

SIGTERM is what ``timeout``, docker and Slurm send: it is treated like Ctrl-C (SIGINT), and
``signal_name`` says which one came (``scvo run`` exits 130 after SIGINT, 143 after SIGTERM).
"""

from __future__ import annotations

import signal

HANDLED = (signal.SIGINT, signal.SIGTERM)
EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}  # 128 + the signal number, the shell convention


class DeferredInterrupt:
    """SIGINT/SIGTERM set a flag the loop checks between frames; a second signal raises
    KeyboardInterrupt at once. Only in the main thread (elsewhere signal handlers cannot be set;
    KeyboardInterrupt still works)."""

    def __init__(self):
        self.requested = False
        self.signal_name: str | None = None  # "SIGINT" | "SIGTERM" once one came
        self._previous: dict[int, object] = {}

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.signal_name = signal.Signals(signum).name

    def install(self) -> None:
        import threading

        if threading.current_thread() is threading.main_thread():
            for s in HANDLED:
                self._previous[s] = signal.signal(s, self._handler)

    def uninstall(self) -> None:
        for s, previous in self._previous.items():
            signal.signal(s, previous)
        self._previous.clear()
