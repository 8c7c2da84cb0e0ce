"""Ctrl-C during a run: stop at the next frame boundary (the state stays consistent) and still
write every output; a second Ctrl-C interrupts at once."""

from __future__ import annotations


class DeferredInterrupt:
    """SIGINT sets a flag the loop checks between frames; a second Ctrl-C interrupts at once.
    Only in the main thread (elsewhere signal handlers cannot be set; KeyboardInterrupt still works)."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def install(self) -> None:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def uninstall(self) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
