# The swarm in containers: a zenoh router, the plant, the aggregator, the agents, a monitor.
#
#   dhn deploy --out deploy --buildings 100 --agents-per-process 10   # credentials, router ACL, compose.env
#   docker compose up --build                                          # router, plant, aggregator, agents
#   docker compose --profile monitor up monitor                        # the dashboard, http://127.0.0.1:8050/
#
# Every session authenticates with its own role's credentials from ./deploy (mounted read-only at
# /deploy) and the router enforces the same deny-by-default access-control roles as `dhn swarm`
# (docs/SECURITY.md); a client without credentials is refused. The router's port is bound to
# 127.0.0.1 unless DHN_ROUTER_BIND=0.0.0.0 is set. The plant and the aggregator write their
# records into ./runs/compose, the run folder `dhn report runs/compose` reads.
name: dhn-swarm

x-run-env: &run-env
  DHN_ROUTER: tcp/router:7447
  DHN_CONTROLLER: ${DHN_CONTROLLER:-fqi}
  DHN_OBJECTIVE: ${DHN_OBJECTIVE:-arbitrage}
  DHN_DAYS: ${DHN_DAYS:-1}
  DHN_START: ${DHN_START:-2014-01-01}
  DHN_SEED: ${DHN_SEED:-0}
  DHN_REALTIME: ${DHN_REALTIME:-0}

x-deploy: &deploy-mount
  type: bind
  source: ./deploy
  target: /deploy
  read_only: true

x-run-dir: &run-dir
  type: bind
  source: ./runs/compose
  target: /results

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    command: ["-c", "/deploy/router.json5", "--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "${DHN_ROUTER_BIND:-127.0.0.1}:7447:7447"
    volumes:
      - *deploy-mount
    restart: unless-stopped

  plant:
    build:
      context: .
      target: full
    image: dhn-tcl-control:full
    command: ["python", "-m", "dhn.plant_sim.node", "--progress"]
    env_file: ./deploy/compose.env
    environment:
      <<: *run-env
      DHN_ZENOH_CONFIG: /deploy/plant.json5
      DHN_RESULT: /results/plant.npz
    volumes:
      - *deploy-mount
      - *run-dir
    depends_on:
      - router

  aggregator:
    build:
      context: .
      target: full
    image: dhn-tcl-control:full
    command: ["python", "-m", "dhn.aggregator.node"]
    env_file: ./deploy/compose.env
    environment:
      <<: *run-env
      DHN_ZENOH_CONFIG: /deploy/aggregator.json5
      DHN_RESULT: /results/aggregator.npz
    volumes:
      - *deploy-mount
      - *run-dir
    depends_on:
      - router

  agents:
    # one container, DHN_AGENT_PROCESSES processes of DHN_AGENTS_PER_PROCESS agents each (compose.env);
    # process j opens its session as user agents-<j>, allowed only its own buildings' keys
    build:
      context: .
      target: agent
    image: dhn-tcl-control:agent
    command: ["python", "-m", "dhn.agents.node"]
    env_file: ./deploy/compose.env
    environment:
      DHN_ROUTER: tcp/router:7447
      DHN_ZENOH_CONFIG: "/deploy/agents-{j}.json5"
      DHN_JOIN_TIMEOUT: "600"
    volumes:
      - *deploy-mount
    depends_on:
      - router
      - plant

  monitor:
    # subscribe-only credentials; the dashboard's port is bound to 127.0.0.1 on the host
    image: dhn-tcl-control:full
    profiles: ["monitor"]
    # the web dashboard (launch/web): 0.0.0.0 inside the container only, so the host's port mapping reaches it;
    # read-only (GET routes, a subscribe-only session); the objective is not on the bus, so it is passed on
    command: ["dhn", "monitor", "--connect", "tcp/router:7447", "--zenoh-config", "/deploy/monitor.json5",
              "--web", "0.0.0.0:8050", "--objective", "${DHN_OBJECTIVE:-arbitrage}"]
    env_file: ./deploy/compose.env
    ports:
      - "127.0.0.1:8050:8050"
    volumes:
      - *deploy-mount
    depends_on:
      - router
