# The application image (the service, workers and the environment). Built on a machine with a Docker engine.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY app ./app
COPY dualarm ./dualarm
COPY jobs ./jobs
COPY replay ./replay
COPY worker ./worker
COPY envs ./envs
COPY storage ./storage
COPY migrations ./migrations
COPY static ./static
# torch==2.13.0 from the default index is a CUDA build of several GB: pass PyTorch's CPU wheel index
# as TORCH_INDEX_URL (docker build --build-arg TORCH_INDEX_URL=...) for a small CPU image.
ARG TORCH_INDEX_URL=""
RUN if [ -n "$TORCH_INDEX_URL" ]; then pip install --no-cache-dir --index-url "$TORCH_INDEX_URL" torch==2.13.0; fi \
 && pip install --no-cache-dir -e .
ENV DUALARM_DATA_DIR=/data DUALARM_HOST=0.0.0.0
VOLUME /data
EXPOSE 8000
CMD ["dualarm", "serve"]
