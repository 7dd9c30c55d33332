"""What runs the controller against the simulator or a log: simulate, replay, scenarios, fault matrix, experiments, bench."""
