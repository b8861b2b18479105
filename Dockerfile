# moldclean service: one process owns the CAN bus → exactly one uvicorn worker.
# Built and checked in CI by scripts/image (podman; see docs/deployment.md).
#
# Two stages, so the image holds the installed service and nothing that only built it: no
# source tree, no pip cache, no pip/setuptools, no test suites of numpy/scipy.

# --- build stage: install the project and its dependencies into a self-contained venv ---------
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
# a C compiler and Python's C headers for the one compiled part, the native cycle core
# (drivers/native: plain C loaded with ctypes, plus a small extension module that makes it
# importable); python:3.11-slim ships the headers, a base built from Debian's python3 gets them
# from libpython3.X-dev. All of it stays in this stage: the run stage gets only the built library
RUN apt-get update -q && apt-get install -y -q --no-install-recommends gcc libc6-dev \
 && { python3 -c "import os, sys, sysconfig; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()['include'], 'Python.h')))" \
      || apt-get install -y -q --no-install-recommends "libpython$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')-dev"; } \
 && rm -rf /var/lib/apt/lists/*
# the dependencies' wheels change far less often than the code: resolve them in their own layer
# from pyproject.toml alone (a stub package), so a code change reuses this layer from the cache
COPY pyproject.toml /src/
RUN python -m venv /opt/moldclean \
 && mkdir -p /src/app /src/drivers /src/configs && touch /src/README.md \
    /src/configs/gantry.toml /src/configs/simulator.toml \
 && /opt/moldclean/bin/pip install -q /src \
 && /opt/moldclean/bin/pip uninstall -q -y moldclean
# the project itself (a regular, non-editable install: the venv does not need /src afterwards);
# then drop what the running service never imports: the dependencies' own test suites, pip and
# setuptools (the venv stays a venv; nothing is installed at run time)
COPY README.md setup.py /src/
COPY app /src/app
COPY drivers /src/drivers
COPY configs /src/configs
RUN /opt/moldclean/bin/pip install -q --no-deps /src \
 && /opt/moldclean/bin/python -c "import drivers.native as n, sys; print(n.status()); sys.exit(n.load() is None)" \
 && find /opt/moldclean/lib -depth -type d -name tests -path '*/site-packages/*' -exec rm -rf {} + \
 && /opt/moldclean/bin/pip uninstall -q -y pip setuptools

# --- run stage -------------------------------------------------------------------------------
FROM python:3.11-slim
# the service user (uid 10001, no login shell) and its data directory, the volume mount point
RUN useradd --uid 10001 --no-create-home --home-dir /data --shell /usr/sbin/nologin moldclean \
 && mkdir -p /data && chown moldclean /data
# the one layer with content: the venv (service, numpy, scipy, python-can, fastapi, uvicorn,
# pydantic and the shipped machine configs under /opt/moldclean/share/moldclean/configs)
COPY --from=build /opt/moldclean /opt/moldclean
ENV PATH=/opt/moldclean/bin:$PATH PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    MOLDCLEAN_DATA_DIR=/data
VOLUME /data
WORKDIR /data
USER moldclean
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"
# bind 0.0.0.0 inside the container only; publish the port to 127.0.0.1 on the host
CMD ["moldclean", "serve", "--host", "0.0.0.0", "--port", "8000"]
