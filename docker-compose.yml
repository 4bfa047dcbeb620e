# The swarm in containers: a zenoh router, the plant, the aggregator, 100 agents, a monitor.
#   docker compose up --build              (then: docker compose run --rm monitor)
# Configuration is by environment variables (docs/PROTOCOL.md, "Configuration"); every node
# connects to the router service. The plant and the aggregator write their records to the
# `results` volume; `dhn swarm` on one host is what writes a full run folder (summary.json ...).
name: dhn-swarm

x-run-env: &run-env
  DHN_ROUTER: tcp/router:7447
  DHN_PREFIX: dhn
  DHN_CONTROLLER: random
  DHN_OBJECTIVE: arbitrage
  DHN_DAYS: "1"
  DHN_START: "2014-01-01"
  DHN_BUILDINGS: "100"
  DHN_SEED: "0"
  DHN_REALTIME: "0"

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"
    restart: unless-stopped

  plant:
    build:
      context: .
      target: full
    image: dhn-tcl-control:full
    command: ["python", "-m", "dhn.plant_sim.node", "--progress"]
    environment:
      <<: *run-env
      DHN_RESULT: /results/plant.pkl
    volumes:
      - results:/results
    depends_on:
      - router

  aggregator:
    build:
      context: .
      target: full
    image: dhn-tcl-control:full
    command: ["python", "-m", "dhn.aggregator.node"]
    environment:
      <<: *run-env
      DHN_RESULT: /results/aggregator.pkl
    volumes:
      - results:/results
    depends_on:
      - router

  agent:
    build:
      context: .
      target: agent
    image: dhn-tcl-control:agent
    command: ["python", "-m", "dhn.agents.node"]
    environment:
      DHN_ROUTER: tcp/router:7447
      DHN_PREFIX: dhn
      DHN_AGENTS_PER_PROCESS: "1"
      DHN_JOIN_TIMEOUT: "600"
    deploy:
      replicas: 100
      resources:
        limits:
          memory: 64M
    depends_on:
      - router
      - plant

  monitor:
    image: dhn-tcl-control:full
    command: ["dhn", "monitor", "--connect", "tcp/router:7447", "--prefix", "dhn"]
    tty: true
    depends_on:
      - router

volumes:
  results: {}
