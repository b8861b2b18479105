"""``drivers.live`` is :mod:`drivers.cycle.live` under the path by which the native cycle core's
modules (``drivers/native.py``, ``drivers/native_cycle.py``) import it."""
import sys

from .cycle import live

sys.modules[__name__] = live
