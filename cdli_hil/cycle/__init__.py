"""One control cycle of Fig. 1: the update that composes the algorithms."""

__all__ = ["controller", "data", "rig"]
