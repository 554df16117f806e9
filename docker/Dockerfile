# Salience: one image, two entrypoints (the same CLI the tests run):
#   salience serve --workers 0   (API replica)     salience worker   (worker host)
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY service ./service
COPY workers ./workers
RUN pip install --no-cache-dir --prefix=/install .

FROM python:3.11-slim
RUN useradd --create-home --uid 10001 salience \
    && mkdir -p /data && chown salience:salience /data
COPY --from=build /install /usr/local
USER salience
ENV SALIENCE_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/data/numba-cache \
    PYTHONUNBUFFERED=1
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s CMD python -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:8000/healthz')" || exit 1
ENTRYPOINT ["salience"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
