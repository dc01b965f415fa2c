# The fmgrasp worker/CLI image: Python 3.11 (pybullet's wheels), installed as the README
# installs it (the same Debian packages; the project with its [bench] extra), run as a
# non-root user with its state on /data.
FROM python:3.11-slim-bookworm
# Open3D's shared libraries need these at import time (the README's apt packages, less
# redis-server, which runs in its own container).
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 1000 fmgrasp && mkdir -p /data && chown fmgrasp:fmgrasp /data
WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY pipeline ./pipeline
COPY workers ./workers
COPY cli ./cli
RUN pip install --no-cache-dir ".[bench]"
USER fmgrasp
ENV FMGRASP_HOME=/data
ENTRYPOINT ["fmgrasp"]
