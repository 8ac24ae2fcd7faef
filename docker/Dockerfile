# CPU image of the perch-jax service. GPU: build with --build-arg EXTRAS=cuda on a CUDA base image.
FROM python:3.11-slim
ARG EXTRAS=""
WORKDIR /app
COPY pyproject.toml README.md ./
COPY perch_jax ./perch_jax
COPY server ./server
COPY clients ./clients
RUN pip install --no-cache-dir ".${EXTRAS:+[$EXTRAS]}" ./clients/python
ENV PERCH_JAX_CACHE=/var/cache/perch-jax
EXPOSE 8000
CMD ["uvicorn", "server.app:create_app", "--factory", "--host", "0.0.0.0", "--port", "8000"]
