# syntax=docker/dockerfile:1.7
# One image for both roles: `api` (default) or `worker` (see docker/entrypoint.sh).
# Build from the repository root:  docker build -f docker/Dockerfile -t fracture .

# --- Python dependencies and the package, into a virtual environment -----------------------
FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
COPY pyproject.toml README.md ./
COPY fracture/ fracture/
# service/web/vendor/ holds the page's pinned third-party modules (committed): no node needed
COPY service/ service/
RUN pip install ".[scaleout]"

# --- runtime: no compilers, a non-root user ---------------------------------------
FROM python:3.11-slim-bookworm AS runtime
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin fracture \
 && mkdir -p /data /app/docker && chown fracture:fracture /data
COPY --from=build /opt/venv /opt/venv
COPY docker/entrypoint.sh docker/healthcheck.py /app/docker/
RUN chmod 0755 /app/docker/entrypoint.sh
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    FRACTURE_DATA_DIR=/data \
    FRACTURE_HOST=0.0.0.0 \
    FRACTURE_PORT=8000
USER fracture
WORKDIR /app
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "/app/docker/healthcheck.py"]
ENTRYPOINT ["/app/docker/entrypoint.sh"]
CMD ["api"]
