# The fmgrasp worker/CLI image: Python 3.11 (pybullet's wheels), the project, nothing else.
FROM python:3.11-slim-bookworm
# Open3D's shared libraries need these at import time.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY pipeline ./pipeline
COPY workers ./workers
COPY cli ./cli
RUN pip install --no-cache-dir .
ENV FMGRASP_HOME=/data OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
ENTRYPOINT ["fmgrasp"]
