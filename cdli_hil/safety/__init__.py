"""Safety: the watchdog that judges each cycle and latches the safe state, the common-mode plausibility checks it
composes, and the latch across processes."""

__all__ = ["latch", "plausibility", "watchdog"]
