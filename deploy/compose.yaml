# The limitrace fleet. This file is the one description of the fleet:
#   docker compose -f deploy/compose.yaml up        runs it in containers;
#   limitrace up  (make up)                          runs the same commands as local processes,
#                                                    with an embedded Zenoh router in place of
#                                                    the `router` service.
# Adding a service to the fleet means adding it here and nothing else.
name: limitrace

x-fleet-env: &fleet-env
  # containers carry no multicast: every service connects to the router explicitly
  LIMITRACE_ZENOH_CONNECT: tcp/router:7447
  LIMITRACE_CAR: ${LIMITRACE_CAR:-ego}
  LIMITRACE_LOG_LEVEL: ${LIMITRACE_LOG_LEVEL:-INFO}
  # the operator token that signs safety requests (`make up` generates one if unset)
  LIMITRACE_TOKEN: ${LIMITRACE_TOKEN:-}
  # 1: start in standby, taken by consumers only once `limitrace swap` makes it active
  LIMITRACE_STANDBY: ${LIMITRACE_STANDBY:-}
  # each container's own Zenoh identity: its secret zenoh_{service} (docs/security.md);
  # `limitrace up` points the same variable at deploy/secrets
  LIMITRACE_SECRETS: /run/secrets
  # one compute thread per process: the fleet's small matrices gain nothing from more, and
  # idle BLAS/OpenMP threads spinning on two cores starve the other services (docs/realtime.md)
  OMP_NUM_THREADS: "1"
  OPENBLAS_NUM_THREADS: "1"
  MKL_NUM_THREADS: "1"
  NUMBA_NUM_THREADS: "1"
  # every Zenoh runtime (rx, tx, accept, net) handed over to one worker thread: half the
  # thread wake-ups of the default pools, and a wake-up costs ~50 µs here (docs/realtime.md)
  ZENOH_RUNTIME: "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"

x-service: &service
  image: limitrace:${LIMITRACE_TAG:-latest}
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment: *fleet-env
  restart: on-failure
  depends_on:
    router:
      condition: service_started

services:
  router:
    image: eclipse/zenoh:1.10.2
    # mode router on tcp/0.0.0.0:7447, users from zenoh_users, access control default deny
    # generated from DESIGN §4's topic table (`limitrace secrets` writes both; docs/security.md)
    command: ["-c", "/run/secrets/zenoh_router_config"]
    secrets: [zenoh_router_config, zenoh_users]
    ports: ["7447:7447"]
    restart: unless-stopped
    x-limitrace:
      role: router   # `limitrace up` embeds this router instead of running the image
      port: 7447
      rt_priority: 10   # it carries the control path's messages (docs/realtime.md)

  sim_bridge:
    <<: *service
    secrets: [zenoh_sim_bridge]
    command: ["limitrace", "run", "sim_bridge", "--rate", "${LIMITRACE_SIM_RATE:-auto}",
              "--track", "${LIMITRACE_TRACK:-yas_north}", "--wait-for-driver",
              "--tick-hz", "100", "--truth-hz", "20"]
    healthcheck:
      test: ["CMD", "limitrace", "health", "sim_bridge"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      # the control path (sim, localizer, controller, monitor) before the rest: SCHED_RR at
      # 10 and nice -5 under `limitrace up` as root (docs/realtime.md)
      nice: -5
      rt_priority: 10

  localizer:
    <<: *service
    secrets: [zenoh_localizer]
    command: ["limitrace", "run", "localizer"]
    depends_on:
      router:
        condition: service_started
      sim_bridge:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "limitrace", "health", "localizer"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      nice: -5
      rt_priority: 10

  perception:
    <<: *service
    secrets: [zenoh_perception]
    command: ["limitrace", "run", "perception"]
    depends_on:
      router:
        condition: service_started
      localizer:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "limitrace", "health", "perception"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s

  controller:
    <<: *service
    secrets: [zenoh_controller]
    # tracks the planner's trajectory on the localizer's estimate
    command: ["limitrace", "run", "controller", "--controller", "${LIMITRACE_CONTROLLER:-cilqr}",
              "--reference", "trajectory", "--state-source", "estimate",
              "--diagnostics-every", "5"]
    depends_on: &controller-deps
      router:
        condition: service_started
      localizer:
        condition: service_healthy
    healthcheck: &controller-health
      test: ["CMD", "limitrace", "health", "controller"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 20s
    x-limitrace:
      variant_env: LIMITRACE_CONTROLLER   # what `limitrace swap controller --to V` sets
      nice: -5
      rt_priority: 10

  # the controller's second slot for a hot swap (README "Hot swap"): starts in standby, takes
  # over when `limitrace swap` switches fleet/active/controller to it
  controller_b:
    <<: *service
    secrets: [zenoh_controller]
    profiles: ["swap"]
    command: ["limitrace", "run", "controller", "--controller",
              "${LIMITRACE_CONTROLLER_B:-osqp_mpc}",
              "--reference", "trajectory", "--state-source", "estimate",
              "--diagnostics-every", "5"]
    environment:
      <<: *fleet-env
      LIMITRACE_STANDBY: "1"
    depends_on: *controller-deps
    healthcheck: *controller-health
    x-limitrace:
      slot_of: controller
      variant_env: LIMITRACE_CONTROLLER_B
      nice: -5
      rt_priority: 10

  world_model:
    <<: *service
    secrets: [zenoh_world_model]
    # learned ego dynamics + interaction (models/world_model), wm/envelope, wm/rollout,
    # and the HTTP API (OpenAPI at http://localhost:8090/docs)
    command: ["limitrace", "run", "world_model", "--http-host", "${LIMITRACE_BIND:-0.0.0.0}",
              "--http-port", "8090"]
    ports: ["127.0.0.1:8090:8090"]
    depends_on:
      router:
        condition: service_started
      localizer:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "limitrace", "health", "world_model"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 20s

  planner:
    <<: *service
    secrets: [zenoh_planner]
    # 36 candidates, world-model futures, S5.5 scoring (LIMITRACE_PLANNER=world_model|
    # world_model_rule|no_world_model|rule|bc|sac). The fleet races world_model_rule until
    # the learned decision (world_model) beats it in bench scenarios (docs/planner.md).
    command: ["limitrace", "run", "planner", "--planner",
              "${LIMITRACE_PLANNER:-world_model_rule}"]
    depends_on: &planner-deps
      router:
        condition: service_started
      world_model:
        condition: service_healthy
    healthcheck: &planner-health
      test: ["CMD", "limitrace", "health", "planner"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 20s
    x-limitrace:
      variant_env: LIMITRACE_PLANNER

  planner_b:
    <<: *service
    secrets: [zenoh_planner]
    profiles: ["swap"]
    command: ["limitrace", "run", "planner", "--planner",
              "${LIMITRACE_PLANNER_B:-no_world_model}"]
    environment:
      <<: *fleet-env
      LIMITRACE_STANDBY: "1"
    depends_on: *planner-deps
    healthcheck: *planner-health
    x-limitrace:
      slot_of: planner
      variant_env: LIMITRACE_PLANNER_B

  safety_monitor:
    <<: *service
    secrets: [zenoh_safety_monitor]
    command: ["limitrace", "run", "safety_monitor", "--expect-planner"]
    depends_on:
      router:
        condition: service_started
      sim_bridge:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "limitrace", "health", "safety_monitor"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      nice: -5
      rt_priority: 10

  # every sample of the car's keys, as it arrived, into MCAP files (docs/recording.md): on with
  # LIMITRACE_RECORD=1 (`make up`, `limitrace up`) or `docker compose --profile record up`
  recorder:
    <<: *service
    secrets: [zenoh_recorder]
    profiles: ["record"]
    command: ["limitrace", "run", "recorder", "--out", "${LIMITRACE_RECORD_DIR:-runs/recordings}",
              "--budget-mb", "${LIMITRACE_RECORD_BUDGET_MB:-4096}"]
    volumes: ["../runs/recordings:/opt/limitrace/runs/recordings"]
    healthcheck:
      test: ["CMD", "limitrace", "health", "recorder"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      enable_env: LIMITRACE_RECORD   # `limitrace up` starts it when this is 1

  # the live fleet over the Foxglove WebSocket protocol on port 8765 (docs/recording.md): on
  # with LIMITRACE_FOXGLOVE=1 (`make up`, `limitrace up`) or `docker compose --profile foxglove`
  foxglove:
    <<: *service
    secrets: [zenoh_foxglove]
    profiles: ["foxglove"]
    command: ["limitrace", "run", "foxglove", "--host", "${LIMITRACE_BIND:-0.0.0.0}",
              "--port", "8765"]
    ports: ["127.0.0.1:8765:8765"]
    healthcheck:
      test: ["CMD", "limitrace", "health", "foxglove"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      enable_env: LIMITRACE_FOXGLOVE
      nice: 5    # a person's view may lag a frame; the car may not

  dashboard:
    <<: *service
    secrets: [zenoh_dashboard]
    # the page and REST API (OpenAPI at /docs) and the viser scene; the mode changes only
    # through POST /api/safety/mode with the operator token (docs/dashboard.md)
    command: ["limitrace", "run", "dashboard", "--http-host", "${LIMITRACE_BIND:-0.0.0.0}",
              "--http-port", "${LIMITRACE_DASHBOARD_PORT:-8080}",
              "--viser-host", "${LIMITRACE_BIND:-0.0.0.0}", "--viser-port", "8081"]
    ports: ["127.0.0.1:${LIMITRACE_DASHBOARD_PORT:-8080}:${LIMITRACE_DASHBOARD_PORT:-8080}",
            "127.0.0.1:8081:8081"]
    healthcheck:
      test: ["CMD", "limitrace", "health", "dashboard"]
      interval: 5s
      timeout: 4s
      retries: 3
      start_period: 10s
    x-limitrace:
      nice: 5    # a person's view may lag a frame; the car may not

# generated by `limitrace secrets` (and `make up`) into deploy/secrets/, git-ignored: one
# Zenoh identity per service, the router's users and its configuration (docs/security.md)
secrets:
  zenoh_router_config:
    file: ./secrets/zenoh_router_config
  zenoh_users:
    file: ./secrets/zenoh_users
  zenoh_sim_bridge:
    file: ./secrets/zenoh_sim_bridge
  zenoh_localizer:
    file: ./secrets/zenoh_localizer
  zenoh_perception:
    file: ./secrets/zenoh_perception
  zenoh_controller:
    file: ./secrets/zenoh_controller
  zenoh_world_model:
    file: ./secrets/zenoh_world_model
  zenoh_planner:
    file: ./secrets/zenoh_planner
  zenoh_safety_monitor:
    file: ./secrets/zenoh_safety_monitor
  zenoh_recorder:
    file: ./secrets/zenoh_recorder
  zenoh_foxglove:
    file: ./secrets/zenoh_foxglove
  zenoh_dashboard:
    file: ./secrets/zenoh_dashboard
