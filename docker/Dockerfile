# A worker/head image for running the funnel on a Ray cluster.
#   docker build -f docker/Dockerfile -t ultrashape-curation .
#   docker run --rm -v $PWD/data:/data ultrashape-curation curate run --input /data/in --output /data/out
FROM python:3.11-slim-bookworm
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 make \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/curation
COPY pyproject.toml README.md ./
COPY curation curation
COPY schemas schemas
COPY pipelines pipelines
RUN pip install --no-cache-dir "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu \
    && pip install --no-cache-dir ".[torch]"
ENV OMP_NUM_THREADS=1
CMD ["curate", "--help"]
