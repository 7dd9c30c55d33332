"""Safety: the watchdog that judges each cycle and latches the safe state, and the latch across processes."""

__all__ = ["latch", "watchdog"]
