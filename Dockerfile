# The rig service. Build: docker build -t ehes-rig .
# Run:   docker run --rm -p 8000:8000 -e RIG_API_TOKEN=... -v rig-data:/data ehes-rig
# The container binds 0.0.0.0 because the port mapping is the boundary; on a
# host, `rig serve` binds 127.0.0.1 unless told otherwise.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 NUMBA_CACHE_DIR=/tmp/numba-cache
WORKDIR /app
COPY pyproject.toml README.md ./
COPY rig ./rig
COPY config ./config
RUN pip install --no-cache-dir . && useradd --create-home rig && mkdir -p /data && chown rig /data
USER rig
VOLUME /data
EXPOSE 8000
CMD ["rig", "serve", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/rig.db", "--export-dir", "/data/exports"]
