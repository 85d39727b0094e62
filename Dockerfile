# The armlab lab server: `docker compose up` (see docker-compose.yml and docs/sessions.md).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/armlab/numba

WORKDIR /app
# dependencies first, so editing code does not reinstall them
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print(chr(10).join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt

COPY armlab armlab
COPY plant plant
COPY controllers controllers
COPY analysis analysis
COPY drivers drivers
COPY sessions sessions
COPY server server
COPY rigs rigs
COPY frontend frontend
RUN pip install --no-deps . \
    && useradd --system --home-dir /data --shell /usr/sbin/nologin armlab \
    && mkdir -p /data /var/cache/armlab/numba \
    && chown -R armlab /data /var/cache/armlab

USER armlab
# inside the container the server must listen on every interface; compose
# publishes the port on the host's loopback only
ENV ARMLAB_HOST=0.0.0.0 \
    ARMLAB_DATA_DIR=/data \
    ARMLAB_FRONTEND_DIR=/app/frontend
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"
CMD ["armlab", "serve", "--host", "0.0.0.0"]
