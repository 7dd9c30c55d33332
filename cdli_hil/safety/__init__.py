"""Safety: the watchdog that judges each cycle and latches the safe state, the common-mode plausibility checks it
composes, the latch across processes, the release."""

__all__ = ["latch", "plausibility", "release", "watchdog"]
