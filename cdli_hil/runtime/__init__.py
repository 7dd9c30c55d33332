"""The period and the trial: clocks and scheduler, the trial loop, real-time set-up, the run log."""

__all__ = ["realtime", "run", "runlog", "scheduler", "trial"]
