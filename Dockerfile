# One image for every role: `serve` (default), `worker`, and Ray nodes (`--entrypoint ray`).
#   docker build -t skillmatch .
#   docker run --rm -v skillmatch-data:/data skillmatch migrate
#   docker run --rm -p 8000:8000 -v skillmatch-data:/data skillmatch
#   docker run --rm -v skillmatch-data:/data skillmatch worker   # (shared DB + artifact dir)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SKILLMATCH_DATA_DIR=/data \
    SKILLMATCH_MIGRATIONS_DIR=/app/migrations

WORKDIR /app

# CPU-only torch first (its own index), so `pip install .` finds it already satisfied.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY trainer ./trainer
COPY service ./service
COPY migrations ./migrations
COPY alembic.ini ./
RUN pip install '.[scale]' \
    && useradd --create-home --uid 10001 skillmatch \
    && mkdir -p /data && chown skillmatch /data

USER skillmatch
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"

ENTRYPOINT ["skillmatch"]
CMD ["serve", "--host", "0.0.0.0"]
