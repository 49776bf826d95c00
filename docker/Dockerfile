# One image for the head and the workers: the project installed as in `make`, Ray's CLI on PATH.
# Build from the repository root:  docker build -f docker/Dockerfile -t belief-mcts .
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /app

# torch first and pinned, CPU build: the default Linux wheel on PyPI is a multi-GB CUDA build
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY common ./common
COPY actors ./actors
COPY learner ./learner
COPY distributed ./distributed
COPY configs ./configs
COPY checkpoints ./checkpoints
COPY benchmarks ./benchmarks
RUN pip install -e .

COPY docker/entrypoint.sh /usr/local/bin/entrypoint.sh
RUN chmod +x /usr/local/bin/entrypoint.sh && useradd --create-home --uid 1000 ray \
    && mkdir -p /app/runs && chown ray /app/runs
USER ray
ENTRYPOINT ["entrypoint.sh"]
CMD ["python", "-m", "distributed.launch", "--help"]
