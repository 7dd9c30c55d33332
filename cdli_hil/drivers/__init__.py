"""CAN I/O: the bus set-up, the DBC codec, the rig over the DBC (RigIO) and the bus tools (check-bus, bus-load)."""

__all__ = ["bus", "busload", "checkbus", "codec", "nodes"]
