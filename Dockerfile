# The planner-svc image: the service (`serve`) and the simulated demo agents (`demo`).
# docker-compose.yml runs it as a zenoh client of the eclipse/zenoh router.
FROM python:3.11-slim

# The zenoh Python binding must match the router image (eclipse/zenoh:1.10.2 in compose).
ARG ZENOH_VERSION=1.10.2

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /src
COPY pyproject.toml README.md ./
COPY planner_svc ./planner_svc
COPY replay ./replay
RUN pip install --no-cache-dir "eclipse-zenoh==${ZENOH_VERSION}" . && rm -rf /src

USER nobody
WORKDIR /tmp
# The zenoh configuration is mounted by compose (deploy/*.json5) at this path.
ENTRYPOINT ["planner-svc"]
CMD ["serve", "--config", "/etc/planner-svc/zenoh.json5"]
