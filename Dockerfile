# Images of the swarm (docker-compose.yml). Two targets:
#   agent  light: the package installed without its dependencies, plus its own `agent` extra
#          (numpy, msgpack, eclipse-zenoh: what an agent process imports; no scipy, sklearn, numba)
#   full   the whole project (plant node, aggregator node, dhn CLI and monitor)
ARG PYTHON=3.11-slim

FROM python:${PYTHON} AS agent
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 OPENBLAS_NUM_THREADS=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY dhn/ dhn/
COPY agents/ agents/
COPY aggregator/ aggregator/
COPY launch/ launch/
COPY plant_sim/ plant_sim/
RUN python -c "import tomllib; print('\\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['optional-dependencies']['agent']))" > /tmp/agent-requirements.txt \
 && pip install -r /tmp/agent-requirements.txt && pip install --no-deps .
CMD ["python", "-m", "dhn.agents.node"]

FROM python:${PYTHON} AS full
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 OPENBLAS_NUM_THREADS=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY agents/ agents/
COPY dhn/ dhn/
COPY aggregator/ aggregator/
COPY launch/ launch/
COPY plant_sim/ plant_sim/
RUN pip install '.[figures,gym,weather,web]'
CMD ["dhn", "--help"]
