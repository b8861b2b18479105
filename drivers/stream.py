"""``drivers.stream`` is :mod:`drivers.cycle.stream` under the path by which the native cycle core's
modules (``drivers/native.py``, ``drivers/native_cycle.py``) import it."""
import sys

from .cycle import stream

sys.modules[__name__] = stream
