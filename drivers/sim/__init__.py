"""CiA 402 drive simulator: a node set on any python-can bus (virtual in-process or vcan0)."""
from .drives import SimulatedDrives
from .node import SimNode

__all__ = ["SimulatedDrives", "SimNode"]
