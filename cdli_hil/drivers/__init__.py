"""CAN I/O: the bus set-up, the DBC codec and its binding, the rig over the DBC
(RigIO), the DBC's names of its readings, the rig of CANopen CiA 402 drives
(its profile and config table, the rig), and the bus tools (check-bus, bus-load)."""

__all__ = ["binding", "bus", "busload", "checkbus", "cia402", "cia402_rig", "codec", "names", "nodes"]
