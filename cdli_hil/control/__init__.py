"""Control of one platform: desired gait, estimation, impedance law, OTD."""
