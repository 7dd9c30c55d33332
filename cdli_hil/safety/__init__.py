"""Safety: the watchdog that judges each cycle and latches the safe state, the latch across processes, the release."""

__all__ = ["latch", "release", "watchdog"]
