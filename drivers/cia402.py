"""``drivers.cia402`` is :mod:`drivers.protocol.cia402` under the path by which the native cycle
core's modules (``drivers/native.py``, ``drivers/native_cycle.py``) import it."""
import sys

from .protocol import cia402

sys.modules[__name__] = cia402
