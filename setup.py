"""The one compiled part: the native cycle core (drivers/_cyclecore.c, see drivers/native.py).

Plain C, no Python headers: the library is loaded with ctypes. Optional: an install without a
C compiler succeeds and the cycle thread runs every cycle in Python (drivers.native.status()).
Everything else about the package is in pyproject.toml.
"""
from setuptools import Extension, setup

setup(ext_modules=[Extension("drivers._cyclecore", ["drivers/_cyclecore.c"], optional=True,
                             extra_compile_args=["-O2", "-std=gnu11"])])
