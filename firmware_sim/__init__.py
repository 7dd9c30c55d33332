"""The simulated CDLI prototype: winch drives, encoders, reel brakes, wrench
sensors, two rigid platforms and a walker, behind CAN nodes that speak the frames
of ``config/cdli.dbc``."""
