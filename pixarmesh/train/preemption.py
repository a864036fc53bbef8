"""SIGTERM / SIGUSR1 handling: ask the training loop to save a checkpoint and exit cleanly.

SLURM sends SIGUSR1 (with `--signal=USR1@120`) or SIGTERM before it kills a job; the handler only sets
a flag, and the loop checks it between optimizer steps, so a checkpoint is never written half-way
through a step.
"""

from __future__ import annotations

import signal
import threading

__all__ = ["PreemptionFlag"]


class PreemptionFlag:
    """Installs handlers for the given signals; `requested` turns true when one arrives."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGUSR1)):
        self._event = threading.Event()
        self.signal_name: str | None = None
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for s in signals:
                self._previous[s] = signal.signal(s, self._handle)

    def _handle(self, signum, frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def request(self, reason: str = "requested") -> None:
        """Ask for a stop without a signal (tests, max-time limits)."""
        self.signal_name = reason
        self._event.set()

    def restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous.clear()
