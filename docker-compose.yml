# planner-svc on a zenoh network: the eclipse/zenoh router, the planning service as a client
# of it, and simulated demo agents (also clients).  Multicast scouting is off everywhere; the
# router's port is published on the host's loopback only.
#
# The default deployment is the secure one (README "Security"): mutual TLS and a default-deny
# access list, from configs that `planner-svc security` generates into deploy/secure/ (it holds
# private keys: never commit it; it is in .gitignore):
#
#   planner-svc security init --agents r1,r2,r3 --fleet demo --out deploy/secure \
#       --router-host router --listen tls/0.0.0.0:7447 --path-in-config /etc/planner-svc/security
#   docker compose up --build          # router + service + one demo run of 3 agents (mTLS + ACL)
#   docker compose run --rm agents     # run the demo agents again
#
# The plain demo (tcp, no authentication, no access control: loopback only, never beyond):
#
#   docker compose --profile insecure up --build router-plain planner-plain agents-plain
name: planner-svc

x-secure-volumes: &secure-volumes
  - ./deploy/secure:/etc/planner-svc/security:ro

services:
  router:
    image: eclipse/zenoh:1.10.2          # = the eclipse-zenoh version the package uses
    command: ["-c", "/etc/planner-svc/security/router.json5"]   # arguments only: the entrypoint is zenohd
    volumes: *secure-volumes
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped

  planner:
    build: .
    image: planner-svc:latest
    command: ["serve", "--config", "/etc/planner-svc/security/service-svc-1.json5", "--service-id", "svc-1",
              "--prefix", "planner", "--workers", "2",
              "--sign-key", "/etc/planner-svc/security/signing/key.pem"]
    volumes: *secure-volumes
    depends_on:
      - router
    restart: on-failure
    stop_signal: SIGTERM
    stop_grace_period: 30s

  agents:
    image: planner-svc:latest
    command: ["demo", "--no-service", "--config", "/etc/planner-svc/security/fleet-demo.json5",
              "--prefix", "planner", "--agents", "3", "--seed", "1", "--wait", "60",
              "--verify-key", "/etc/planner-svc/security/signing/public.pem"]
    volumes: *secure-volumes
    depends_on:
      - planner
    restart: "no"

  router-plain:
    profiles: ["insecure"]
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7448:7447"
    networks:
      plain:
        aliases: [router]
    restart: unless-stopped

  planner-plain:
    profiles: ["insecure"]
    build: .
    image: planner-svc:latest
    command: ["serve", "--config", "/etc/planner-svc/zenoh.json5", "--prefix", "planner", "--workers", "2"]
    volumes:
      - ./deploy/service.json5:/etc/planner-svc/zenoh.json5:ro
    networks: [plain]
    depends_on:
      - router-plain
    restart: on-failure
    stop_signal: SIGTERM
    stop_grace_period: 30s

  agents-plain:
    profiles: ["insecure"]
    image: planner-svc:latest
    command: ["demo", "--no-service", "--config", "/etc/planner-svc/zenoh.json5", "--prefix", "planner",
              "--agents", "3", "--seed", "1", "--wait", "60"]
    volumes:
      - ./deploy/agents.json5:/etc/planner-svc/zenoh.json5:ro
    networks: [plain]
    depends_on:
      - planner-plain
    restart: "no"

networks:
  plain: {}
