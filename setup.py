"""The one compiled part: the native cycle core (drivers/_cyclecore.c, see drivers/native.py).

A CPython extension module, ``drivers._cyclecore`` (its init function and boundary table in
drivers/_cyclecore_module.c), so the import system finds it by its name; its functions are
called through ctypes. Optional: an install without a C compiler succeeds and
the cycle thread runs every cycle in Python (drivers.native.status()). Its header,
drivers/_cyclecore.h, is also read by drivers/native.py at run time, so it ships with the
package and a change to it rebuilds the core. Everything else about the package is in
pyproject.toml.
"""
from setuptools import Extension, setup
from setuptools.command.build_py import build_py

HEADER = "_cyclecore.h"


class BuildPy(build_py):
    """build_py that also installs drivers/_cyclecore.h (the package data of pyproject.toml
    stays as it is there)."""

    def finalize_options(self):
        data = self.distribution.package_data
        if data is None:
            data = self.distribution.package_data = {}
        if HEADER not in data.setdefault("drivers", []):
            data["drivers"].append(HEADER)
        super().finalize_options()


setup(cmdclass={"build_py": BuildPy},
      ext_modules=[Extension("drivers._cyclecore",
                             ["drivers/_cyclecore.c", "drivers/_cyclecore_module.c"],
                             depends=[f"drivers/{HEADER}"], optional=True,
                             extra_compile_args=["-O2", "-std=gnu11"])])
