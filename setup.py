"""The one compiled part: the native cycle core (drivers/native/_cyclecore.c, see drivers/native/__init__.py).

A CPython extension module, ``drivers.native._cyclecore`` (its init function and boundary table in
drivers/native/_cyclecore_module.c), so the import system finds it by its name; its functions are
called through ctypes. Optional: an install without a C compiler succeeds and
the cycle thread runs every cycle in Python (drivers.native.status()). Its header,
drivers/native/_cyclecore.h, is also read by drivers/native/__init__.py at run time, so it ships with the
package and a change to it rebuilds the core. Everything else about the package is in
pyproject.toml.
"""
from setuptools import Extension, setup
from setuptools.command.build_py import build_py

HEADER = "_cyclecore.h"


class BuildPy(build_py):
    """build_py that also installs drivers/native/_cyclecore.h (the package data of pyproject.toml
    stays as it is there)."""

    def finalize_options(self):
        data = self.distribution.package_data
        if data is None:
            data = self.distribution.package_data = {}
        if HEADER not in data.setdefault("drivers.native", []):
            data["drivers.native"].append(HEADER)
        super().finalize_options()


setup(cmdclass={"build_py": BuildPy},
      ext_modules=[Extension("drivers.native._cyclecore",
                             ["drivers/native/_cyclecore.c", "drivers/native/_cyclecore_module.c"],
                             depends=[f"drivers/native/{HEADER}"], optional=True,
                             extra_compile_args=["-O2", "-std=gnu11"])])
