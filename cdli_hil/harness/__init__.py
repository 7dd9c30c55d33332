"""What runs the controller against the simulator or a log: simulate, replay, scenarios, fault matrix, campaigns,
experiments, bench."""

__all__ = ["baselines", "bench", "campaign", "experiment", "faultmatrix", "replay", "scenarios", "simulate", "walker",
           "workspace_report"]
