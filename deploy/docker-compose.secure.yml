# The compose demo as a secured studio: mutual TLS to the router, which enforces the shot's
# access-control list by certificate common name (default deny). An override of
# docker-compose.yml: the same services, each presenting its own identity's certificate.
#
#   skyrail certs deploy/certs --shot shots/demo.toml --host router    # once (see deploy/README.md, 6)
#   sudo chown -R 10001 deploy/certs                                   # the image's user reads the keys (mode 0600)
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up --build --exit-code-from coordinator
#
# `--host router`: clients reach the router by its service name, which its certificate must name.
# Each command's identity is its default (router, coordinator, scene, the agent's drone,
# monitor: observer); `--identity NAME` says it explicitly. tests/test_deploy.py checks this file.
name: skyrail

x-certs: &certs
  volumes:
    - ./certs:/opt/skyrail/deploy/certs:ro

services:
  router:
    <<: *certs
    command: skyrail router --config deploy/zenoh/router.json5 --listen tls/0.0.0.0:7447 --secure deploy/certs --shot shots/demo.toml

  coordinator:
    <<: *certs
    command: skyrail coordinator --shot shots/demo.toml --wait 120 --config deploy/zenoh/client.json5 --connect tls/router:7447 --secure deploy/certs

  scene:
    <<: *certs
    command: skyrail scene --shot shots/demo.toml --config deploy/zenoh/client.json5 --connect tls/router:7447 --secure deploy/certs

  agent-cam1:
    <<: *certs
    command: skyrail agent --drone cam1 --shot shots/demo.toml --link fake:// --config deploy/zenoh/client.json5 --connect tls/router:7447 --secure deploy/certs

  agent-cam2:
    <<: *certs
    command: skyrail agent --drone cam2 --shot shots/demo.toml --link fake:// --config deploy/zenoh/client.json5 --connect tls/router:7447 --secure deploy/certs

  monitor:
    <<: *certs
    command: skyrail monitor --shot shots/demo.toml --period 2 --config deploy/zenoh/client.json5 --connect tls/router:7447 --secure deploy/certs --identity observer
