"""Control of one platform: desired gait, estimation, impedance law, OTD."""

__all__ = ["estimation", "gait", "impedance", "otd"]
