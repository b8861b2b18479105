"""``drivers.codec`` is :mod:`drivers.protocol.codec` under the path by which the native cycle
core's modules (``drivers/native.py``, ``drivers/native_cycle.py``) import it."""
import sys

from .protocol import codec

sys.modules[__name__] = codec
