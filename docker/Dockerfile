# The cluster image: the official Ray image of the Ray version pyproject.toml pins (Python 3.11, CPU),
# with this project and the system libraries scripts/setup.sh installs. Head and worker pods run it
# (docker/rayjob.yaml), and so can a single machine:
#   docker build -f docker/Dockerfile -t ultrashape-curation:0.1.0 .
#   docker run --rm -v $PWD/data:/data ultrashape-curation:0.1.0 curate run --input /data/in --output /data/out
# Push it to a registry your cluster pulls from and name that image in docker/rayjob.yaml.
# (tests/docker/test_cluster_files.py checks that the tag below is the pinned Ray version.)
FROM rayproject/ray:2.61.0-py311-cpu

# Open3D needs libusb-1.0 at import time and libGL; libgomp for OpenMP kernels. The image's user is
# `ray`, with passwordless sudo.
RUN sudo apt-get update \
    && sudo apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libgl1 \
    && sudo rm -rf /var/lib/apt/lists/*

WORKDIR /home/ray/curation
COPY --chown=ray:users pyproject.toml README.md ./
COPY --chown=ray:users curation curation
COPY --chown=ray:users schemas schemas
COPY --chown=ray:users pipelines pipelines
COPY --chown=ray:users configs configs
# The funnel's pinned dependencies (ray[data,default] at the image's own version). The generator's torch
# extra is left out: nothing the funnel runs imports torch.
RUN pip install --no-cache-dir . && curate --help > /dev/null

ENV OMP_NUM_THREADS=1
CMD ["curate", "--help"]
