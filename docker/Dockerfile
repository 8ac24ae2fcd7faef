# CPU image of the perch-jax service.
#   docker build -f docker/Dockerfile -t perch-jax:cpu .
#   docker run -p 8000:8000 -v perch-data:/data perch-jax:cpu
# The same install as `make install` (pyproject.toml pins every version), without the dev extra.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY perch_jax ./perch_jax
COPY server ./server
COPY clients ./clients
RUN pip install --no-cache-dir . ./clients/python
ENV PERCH_DATA_DIR=/data \
    PERCH_JAX_CACHE=/data/cache
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"
CMD ["perch-jax", "serve", "--host", "0.0.0.0", "--port", "8000"]
