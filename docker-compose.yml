# planner-svc on a zenoh network: the eclipse/zenoh router, the planning service as a client
# of it, and simulated demo agents (also clients).  Multicast scouting is off everywhere; the
# router's port is published on the host's loopback only.
#
#   docker compose up --build          # router + service + one demo run of 3 agents
#   docker compose run --rm agents     # run the demo agents again
name: planner-svc

services:
  router:
    image: eclipse/zenoh:1.10.2          # = the eclipse-zenoh version the package uses
    command: ["-c", "/etc/zenoh/router.json5"]   # arguments only: the image's entrypoint is zenohd
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped

  planner:
    build: .
    image: planner-svc:latest
    command: ["serve", "--config", "/etc/planner-svc/zenoh.json5", "--prefix", "planner", "--workers", "2"]
    volumes:
      - ./deploy/service.json5:/etc/planner-svc/zenoh.json5:ro
    depends_on:
      - router
    restart: on-failure
    stop_signal: SIGTERM
    stop_grace_period: 30s

  agents:
    image: planner-svc:latest
    command: ["demo", "--no-service", "--config", "/etc/planner-svc/zenoh.json5", "--prefix", "planner",
              "--agents", "3", "--seed", "1", "--wait", "60"]
    volumes:
      - ./deploy/agents.json5:/etc/planner-svc/zenoh.json5:ro
    depends_on:
      - planner
    restart: "no"
