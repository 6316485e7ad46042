# A multi-host example of the pipeline: two zenohd routers in a mesh, one per host, and the lsq
# stage as two workers hashed by train id (`--shard i/2`, services/shard.py), both on the
# second host. Host a: `router`, trackstore, kbf, aggregator; host b: `router-b` (connected
# to `router`, deploy/zenoh-router-b.json5) and lsq-0, lsq-1 (clients of router-b,
# deploy/zenoh-client-b.json5). On one machine both hosts are containers on compose's default
# network; on two machines, run each host's part there and give router-b the other's address
# in place of tcp/router:7447. The workers share the volume of their state folder
# (`--state-dir`: a dying worker's trains are taken with their synchronisation by the other);
# across machines that folder is a shared mount. It is the pipeline of `railgrip up --host a`
# and `--host b` with [[host]] tables (README); docs/SCALING.md sizes it.
#
#   docker compose -f compose.mesh.yaml up -d --build
#   railgrip replay --fast recordings/step_full.mcap   # on the machine: feeds 127.0.0.1:7447
#   railgrip status                                    # every service, over either router
#
# compose.yaml is the one-router pipeline (written by deploy/make_compose.py); this file is
# kept by hand and checked by tests/unit/test_compose_mesh.py.

name: "railgrip-mesh"

services:
  # host a's router: zenohd with deploy/zenoh-router.json5 (tcp/router:7447 on the network)
  router:
    image: "eclipse/zenoh:1.10.2"
    command: ["--config", "/etc/zenoh/zenoh-router.json5"]
    init: true
    restart: "unless-stopped"
    ports:
      - "127.0.0.1:7447:7447"  # the machine's loopback only (railgrip replay / status)
    volumes: ["./deploy/zenoh-router.json5:/etc/zenoh/zenoh-router.json5:ro"]

  # host b's router, meshed with host a's (deploy/zenoh-router-b.json5 connects to it)
  router-b:
    image: "eclipse/zenoh:1.10.2"
    command: ["--config", "/etc/zenoh/zenoh-router.json5"]
    init: true
    restart: "unless-stopped"
    depends_on:
      router:
        condition: "service_started"
    volumes: ["./deploy/zenoh-router-b.json5:/etc/zenoh/zenoh-router.json5:ro"]

  # host a: serve track irregularity d(x) by route and chainage
  trackstore:
    build: "."
    image: "railgrip"
    command: ["trackstore", "--zenoh-config", "/etc/railgrip/zenoh-client.json5", "--fleet", "default", "--instance", "trackstore"]
    init: true
    restart: "unless-stopped"
    stop_signal: "SIGINT"
    stop_grace_period: "10s"
    healthcheck:
      test: ["CMD", "railgrip", "status", "--zenoh-config", "/etc/railgrip/zenoh-client.json5",
        "--fleet", "default", "--service", "trackstore", "--instance", "trackstore", "--timeout", "2"]
      interval: "10s"
      timeout: "10s"
      retries: 3
      start_period: "60s"
    depends_on:
      router:
        condition: "service_started"
    volumes:
      - "./deploy/zenoh-client.json5:/etc/railgrip/zenoh-client.json5:ro"
      - "data:/data"

  # host a: Kalman-Bucy filter service: sensor frames -> creep estimates
  kbf:
    build: "."
    image: "railgrip"
    command: ["kbf", "--zenoh-config", "/etc/railgrip/zenoh-client.json5", "--fleet", "default", "--instance", "kbf"]
    init: true
    restart: "unless-stopped"
    stop_signal: "SIGINT"
    stop_grace_period: "10s"
    healthcheck:
      test: ["CMD", "railgrip", "status", "--zenoh-config", "/etc/railgrip/zenoh-client.json5",
        "--fleet", "default", "--service", "kbf", "--instance", "kbf", "--timeout", "2"]
      interval: "10s"
      timeout: "10s"
      retries: 3
      start_period: "60s"
    depends_on:
      router:
        condition: "service_started"
      lsq-0:
        condition: "service_healthy"
      lsq-1:
        condition: "service_healthy"
    volumes:
      - "./deploy/zenoh-client.json5:/etc/railgrip/zenoh-client.json5:ro"
      - "data:/data"

  # host b: lsq worker 0 of 2, the trains a stable hash of their id gives it
  lsq-0:
    build: "."
    image: "railgrip"
    command: ["lsq", "--zenoh-config", "/etc/railgrip/zenoh-client-b.json5", "--fleet", "default", "--instance", "lsq-0", "--shard", "0/2", "--state-dir", "/state/lsq"]
    init: true
    restart: "unless-stopped"
    stop_signal: "SIGINT"
    stop_grace_period: "10s"
    healthcheck:
      test: ["CMD", "railgrip", "status", "--zenoh-config", "/etc/railgrip/zenoh-client-b.json5",
        "--fleet", "default", "--service", "lsq", "--instance", "lsq-0", "--timeout", "2"]
      interval: "10s"
      timeout: "10s"
      retries: 3
      start_period: "60s"
    depends_on:
      router-b:
        condition: "service_started"
      trackstore:
        condition: "service_healthy"
      aggregator:
        condition: "service_healthy"
    volumes:
      - "./deploy/zenoh-client-b.json5:/etc/railgrip/zenoh-client-b.json5:ro"
      - "data:/data"
      - "lsq-state:/state"

  # host b: lsq worker 1 of 2, the trains a stable hash of their id gives it
  lsq-1:
    build: "."
    image: "railgrip"
    command: ["lsq", "--zenoh-config", "/etc/railgrip/zenoh-client-b.json5", "--fleet", "default", "--instance", "lsq-1", "--shard", "1/2", "--state-dir", "/state/lsq"]
    init: true
    restart: "unless-stopped"
    stop_signal: "SIGINT"
    stop_grace_period: "10s"
    healthcheck:
      test: ["CMD", "railgrip", "status", "--zenoh-config", "/etc/railgrip/zenoh-client-b.json5",
        "--fleet", "default", "--service", "lsq", "--instance", "lsq-1", "--timeout", "2"]
      interval: "10s"
      timeout: "10s"
      retries: 3
      start_period: "60s"
    depends_on:
      router-b:
        condition: "service_started"
      trackstore:
        condition: "service_healthy"
      aggregator:
        condition: "service_healthy"
    volumes:
      - "./deploy/zenoh-client-b.json5:/etc/railgrip/zenoh-client-b.json5:ro"
      - "data:/data"
      - "lsq-state:/state"

  # host a: network adhesion picture: segments, alerts, queries
  aggregator:
    build: "."
    image: "railgrip"
    command: ["aggregator", "--zenoh-config", "/etc/railgrip/zenoh-client.json5", "--fleet", "default", "--instance", "aggregator", "--snapshot", "/state/picture.json", "--snapshot-interval", "0.5"]
    init: true
    restart: "unless-stopped"
    stop_signal: "SIGINT"
    stop_grace_period: "10s"
    healthcheck:
      test: ["CMD", "railgrip", "status", "--zenoh-config", "/etc/railgrip/zenoh-client.json5",
        "--fleet", "default", "--service", "aggregator", "--instance", "aggregator", "--timeout", "2"]
      interval: "10s"
      timeout: "10s"
      retries: 3
      start_period: "60s"
    depends_on:
      router:
        condition: "service_started"
    volumes:
      - "./deploy/zenoh-client.json5:/etc/railgrip/zenoh-client.json5:ro"
      - "data:/data"
      - "aggregator-state:/state"

volumes:
  # every railgrip container's working directory (/data)
  data: {}
  # the lsq workers' --state-dir (each train's synchronisation, by worker), shared by both
  lsq-state: {}
  # aggregator's --snapshot file
  aggregator-state: {}
