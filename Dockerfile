# The planner-svc image: the service (`serve`) and the simulated demo agents (`demo`).
# docker-compose.yml runs it as a zenoh client of the eclipse/zenoh router.
FROM python:3.11-slim

# The zenoh Python binding must match the router image (eclipse/zenoh:1.10.2 in compose).
ARG ZENOH_VERSION=1.10.2

# The planner's compiled kernels live in the image (compiled once, at build time, below), not in
# a temporary folder that every container would fill again. The folder stays writable for the
# runtime user: numba uses a cache folder only where it can write.
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PLANNER_SVC_CACHE_DIR=/opt/planner-svc/cache

WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY planner_svc ./planner_svc
COPY replay ./replay
RUN pip install --no-cache-dir "eclipse-zenoh==${ZENOH_VERSION}" . && rm -rf /src \
    && cd / && planner-svc warmup \
    && chown -R nobody:nogroup /opt/planner-svc/cache

USER nobody
WORKDIR /tmp
# The zenoh configuration is mounted by compose (deploy/*.json5) at this path.
ENTRYPOINT ["planner-svc"]
CMD ["serve", "--config", "/etc/planner-svc/zenoh.json5"]
