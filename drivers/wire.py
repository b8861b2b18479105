"""``drivers.wire`` is :mod:`drivers.transport.wire` under the path by which the native cycle core's
modules (``drivers/native.py``, ``drivers/native_cycle.py``) import it."""
import sys

from .transport import wire

sys.modules[__name__] = wire
