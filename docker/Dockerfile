# syntax=docker/dockerfile:1
# A slim CPU image of acpstudy: CPU-only torch, MuJoCo (self-contained wheels, no display needed
# for training), optuna-dashboard and the PostgreSQL driver (psycopg 3). The entry point is the
# `acpstudy` command, so a container runs e.g. `worker --study NAME --storage URL`.
#
# Build from the repository root (the build context must hold pyproject.toml):
#   docker build -f docker/Dockerfile -t acpstudy:latest .

FROM python:3.11-slim

# torch comes from PyTorch's CPU wheel index: the default PyPI wheel pulls in the CUDA libraries
# (several GB). pyproject.toml pins torch==2.13.0, which the +cpu build satisfies.
ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
# Extra pip requirements, e.g. --build-arg EXTRA_PACKAGES=boto3 for s3:// artifact stores.
ARG EXTRA_PACKAGES=""

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    ACPSTUDY_CACHE=/cache \
    ACPSTUDY_TORCH_THREADS=1 \
    OMP_NUM_THREADS=1

# The non-root user the containers run as, and the two mount points it writes to. Docker copies a
# directory's owner into an empty named volume mounted over it, so the volumes become writable.
RUN groupadd --gid 1000 acpstudy \
    && useradd --uid 1000 --gid acpstudy --create-home --shell /usr/sbin/nologin acpstudy \
    && mkdir -p /cache /artifacts \
    && chown acpstudy:acpstudy /cache /artifacts

# The big layer first, so that code changes do not download torch again.
RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}"

WORKDIR /opt/acpstudy
COPY pyproject.toml README.md ./
COPY acpstudy ./acpstudy
RUN pip install . ${EXTRA_PACKAGES} \
    && python -c "import acpstudy, mujoco, optuna, optuna_dashboard, psycopg, torch; print('torch', torch.__version__)"

USER acpstudy
WORKDIR /home/acpstudy

ENTRYPOINT ["acpstudy"]
CMD ["--help"]
