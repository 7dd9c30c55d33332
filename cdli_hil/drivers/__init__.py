"""CAN I/O: the bus set-up, the DBC codec and its binding, the rig over the DBC
(RigIO), the DBC's names of its readings, and the bus tools (check-bus, bus-load)."""

__all__ = ["binding", "bus", "busload", "checkbus", "codec", "names", "nodes"]
