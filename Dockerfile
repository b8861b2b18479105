# moldclean service: one process owns the CAN bus → exactly one uvicorn worker.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 MOLDCLEAN_DATA_DIR=/data
WORKDIR /app
COPY pyproject.toml README.md ./
COPY app ./app
COPY drivers ./drivers
COPY configs ./configs
RUN pip install --no-cache-dir . \
 && useradd --system --uid 10001 --home /data moldclean \
 && mkdir -p /data && chown moldclean /data
USER moldclean
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=20s --retries=3 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"
# bind 0.0.0.0 inside the container only; publish the port to 127.0.0.1 on the host
CMD ["moldclean", "serve", "--host", "0.0.0.0", "--port", "8000"]
