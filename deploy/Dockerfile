# The one image every limitrace service runs (see deploy/compose.yaml).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /opt/limitrace

# torch first, as the CPU build, so the package's `torch` requirement is already met
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0

COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY racing ./racing
COPY services ./services
COPY dashboard ./dashboard
COPY deploy ./deploy
COPY models ./models
RUN pip install .

# The command comes from compose.yaml, e.g. ["limitrace", "run", "sim_bridge"].
CMD ["limitrace", "--help"]
