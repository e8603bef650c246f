# The pipeline as containers: the authenticated bus router and one container per service, all from the one image
# of the Dockerfile, each running the command services/launch/argv.py gives that service (tests/test_deployment.py
# holds the two together). `docker compose up` waits for a real headset; `docker compose --profile sim-headset up`
# adds the simulated one. docs/deployment.md: credentials, ports, volumes, pairing, and splitting across hosts.
#
# The bus: services.runtime.router on tls/7447 with mTLS, user/password logins and the access-control rules of the
# topic registry; every service logs in as its role with the credentials `make credentials` makes (the same set
# `make run` uses), each container seeing only its own role's directory and the health check's.
#
# Settings, from the environment or an .env file beside this one:
#   CELL (ur5_trio), SCENARIO (C)                 as for `make run`
#   ZENOH_ROUTER (tls/router:7447)                the router the services are clients of; another host's for a split
#   ZENOH_PUBLISH_ADDR (127.0.0.1)                the host address the router's port 7447 is published on
#   TELEOP_CREDENTIALS (./out/bus-credentials)    the bus credentials on the host (make credentials)
#   BRIDGE_HOST (localhost)                       the headset PC's LAN name or IP, put into the bridge's certificate
#   TELEOP_PAIRING_CODE (a new one a start)       a fixed pairing code
#   TELEOP_LOGS (./logs)                          where the MCAP logs go on the host

x-service: &service
  image: multiarm-teleop
  build: .
  init: true  # a PID 1 that reaps children (the bridge runs openssl) and passes SIGTERM on
  stop_grace_period: 10s  # the launcher's --stop-timeout: time to close the log with its summary and index
  # The launcher's supervision (--restarts 3 --restart-window 60 --restart-delay 0.1): a service that dies is
  # started again while the others keep running. `docker compose up` keeps to `restart` (at most 3 restarts; the
  # engine's delay doubles from 100 ms); a stack deploy to `deploy.restart_policy`, the launcher's numbers.
  restart: "on-failure:3"
  deploy:
    restart_policy: {condition: on-failure, delay: 100ms, max_attempts: 3, window: 60s}

x-health: &health
  interval: 5s
  timeout: 10s
  retries: 3
  start_period: 120s  # the planner compiles its IK kernels (numba) at start

services:
  router:
    <<: *service
    # The zenoh of requirements.lock in the project's image, so its rules are generated from the same registry as
    # the code's. TLS only, with client certificates: this port may be published on the LAN.
    command: ["python", "-m", "services.runtime.router", "--credentials", "/credentials", "--listen",
              "tls/0.0.0.0:7447", "--cell", "${CELL:-ur5_trio}"]
    ports:
      # Loopback only (for tools on the host) unless a split across hosts needs it on the LAN (docs/deployment.md).
      - "${ZENOH_PUBLISH_ADDR:-127.0.0.1}:7447:7447"
    volumes:
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/router:/credentials/router:ro"
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/health_check:/credentials/health_check:ro"
    healthcheck:
      test: ["CMD", "python", "-m", "services.runtime.health", "--cell", "${CELL:-ur5_trio}", "router",
             "--bus-mode", "client", "--bus-connect", "tls/127.0.0.1:7447",
             "--bus-credentials", "/credentials/health_check"]
      interval: 2s
      timeout: 10s
      retries: 15

  recorder:
    <<: *service
    command: ["python", "-m", "services.recorder.service", "--cell", "${CELL:-ur5_trio}", "--out", "/logs",
              "--meta", "launcher=docker-compose", "--meta", "scenario=${SCENARIO:-D}", "--meta", "input=udp",
              "--meta", "limiter=on",
              "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
              "--bus-credentials", "/credentials/recorder"]
    volumes:
      - "${TELEOP_LOGS:-./logs}:/logs"  # a directory: the recorder names each log by cell, scenario and time
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/recorder:/credentials/recorder:ro"
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/health_check:/credentials/health_check:ro"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "services.runtime.health", "--cell", "${CELL:-ur5_trio}", "recorder",
             "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
             "--bus-credentials", "/credentials/health_check"]
    depends_on:
      router:
        condition: service_healthy

  # As the launcher does: the recorder up first, so its subscriber exists before anyone publishes.
  simulator:
    <<: *service
    command: ["python", "-m", "services.simulator.service", "--cell", "${CELL:-ur5_trio}",
              "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
              "--bus-credentials", "/credentials/simulator"]
    volumes:
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/simulator:/credentials/simulator:ro"
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/health_check:/credentials/health_check:ro"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "services.runtime.health", "--cell", "${CELL:-ur5_trio}", "simulator",
             "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
             "--bus-credentials", "/credentials/health_check"]
    depends_on:
      recorder:
        condition: service_healthy

  planner:
    <<: *service
    command: ["python", "-m", "services.planner.service", "--cell", "${CELL:-ur5_trio}", "--scenario",
              "${SCENARIO:-D}", "--state-timeout", "60.0",
              "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
              "--bus-credentials", "/credentials/planner"]
    volumes:
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/planner:/credentials/planner:ro"
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/health_check:/credentials/health_check:ro"
    healthcheck:
      <<: *health
      # healthy once following (its start walk over), as the launcher waits: the simulated headset starts then
      test: ["CMD", "python", "-m", "services.runtime.health", "--cell", "${CELL:-ur5_trio}", "planner",
             "--following", "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
             "--bus-credentials", "/credentials/health_check"]
    depends_on:
      recorder:
        condition: service_healthy

  input_bridge:
    <<: *service
    # Bound to all of the container's addresses; what reaches them is decided by the ports below. The plain
    # HTTP page is published on the host's loopback only, for `adb reverse`.
    command: ["python", "-m", "services.input_bridge.service", "--cell", "${CELL:-ur5_trio}",
              "--udp-host", "0.0.0.0", "--udp-port", "9870", "--operator-xyz", "0.0", "0.0", "0.0",
              "--operator-yaw-deg", "0.0", "--web-host", "0.0.0.0", "--http-host", "0.0.0.0",
              "--state-dir", "/state", "--tls-name", "${BRIDGE_HOST:-localhost}",
              "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
              "--bus-credentials", "/credentials/input_bridge"]
    environment:
      TELEOP_PAIRING_CODE: "${TELEOP_PAIRING_CODE:-}"  # empty: a new code at every start
    ports:
      - "9870:9870/udp"  # controller packets from a native headset app (docs/udp_protocol.md)
      - "8443:8443"  # the WebXR page over HTTPS, for a headset on the LAN
      - "127.0.0.1:8080:8080"  # the page over plain HTTP, for a headset on adb reverse
    volumes:
      - "bridge-state:/state"  # the certificate survives restarts, so its fingerprint stays the one accepted
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/input_bridge:/credentials/input_bridge:ro"
      - "${TELEOP_CREDENTIALS:-./out/bus-credentials}/health_check:/credentials/health_check:ro"
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "services.runtime.health", "--cell", "${CELL:-ur5_trio}", "input_bridge",
             "--bus-mode", "client", "--bus-connect", "${ZENOH_ROUTER:-tls/router:7447}",
             "--bus-credentials", "/credentials/health_check"]
    depends_on:
      recorder:
        condition: service_healthy

  # The simulated headset of `make run`: plays the trajectory into the bridge, signed with the code the bridge
  # wrote into its state directory, then exits.
  headset_sim:
    <<: *service
    profiles: ["sim-headset"]
    restart: "no"  # it plays the trajectory once, as the launcher's
    deploy:
      restart_policy: {condition: none}
    command: ["python", "-m", "services.input_bridge.headset_sim", "--to", "input_bridge:9870",
              "--trajectory", "teleop", "--rate", "144.0", "--cell", "${CELL:-ur5_trio}",
              "--operator-xyz", "0.0", "0.0", "0.0", "--operator-yaw-deg", "0.0",
              "--pairing-code-file", "/state/pairing_code"]
    volumes:
      - "bridge-state:/state:ro"
    depends_on:
      simulator:
        condition: service_healthy
      planner:
        condition: service_healthy
      input_bridge:
        condition: service_healthy

volumes:
  bridge-state:
