# btexec: the executive (with the PyBullet world) and the example skill servers.
#
#   make image && docker compose up      (or podman-compose up; images from `make image`)
#   btexec skills --address 127.0.0.1:50051
#
# The record (SQLite) is kept in the named volume btexec-db across restarts. Every service
# checks itself through the gRPC health service; the executive starts once its skill server
# is healthy. basic and robot offer some skills under the same ids (estimate_pose,
# dio_read_input, enable_motion), so the executive registers one of them: basic by default,
# BTEXEC_SKILL_SERVERS=skills-robot:50053 for the robot cell.

x-skill-server: &skill-server
  image: localhost/btexec-skill-server:latest
  build:
    context: .
    target: skill-server
  restart: unless-stopped

services:
  skills-basic:
    <<: *skill-server
    command: ["python", "examples/skills/basic.py", "--listen", "0.0.0.0:50052", "--insecure"]
    environment:
      SKILL_SERVER_PORT: "50052"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - >-
          import os, sys, grpc; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g;
          stub = g.HealthStub(grpc.insecure_channel('127.0.0.1:' + os.environ['SKILL_SERVER_PORT']));
          sys.exit(stub.Check(h.HealthCheckRequest(), timeout=3).status != h.HealthCheckResponse.SERVING)
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  skills-robot:
    <<: *skill-server
    command: ["python", "examples/skills/robot.py", "--listen", "0.0.0.0:50053", "--insecure"]
    environment:
      SKILL_SERVER_PORT: "50053"
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - >-
          import os, sys, grpc; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g;
          stub = g.HealthStub(grpc.insecure_channel('127.0.0.1:' + os.environ['SKILL_SERVER_PORT']));
          sys.exit(stub.Check(h.HealthCheckRequest(), timeout=3).status != h.HealthCheckResponse.SERVING)
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  executive:
    image: localhost/btexec-executive:latest
    build:
      context: .
      target: executive
    command: ["serve"]
    environment:
      BTEXEC_LISTEN: 0.0.0.0:50051
      # Plaintext between the containers for now (TLS and tokens as secrets: docs/security.md).
      BTEXEC_INSECURE: "1"
      # Skill servers reach the in-process world here (not at 0.0.0.0).
      BTEXEC_ADVERTISE: executive:50051
      BTEXEC_ADDRESS: 127.0.0.1:50051
      BTEXEC_DB: /var/lib/btexec/btexec.db
      BTEXEC_SKILL_SERVERS: ${BTEXEC_SKILL_SERVERS:-skills-basic:50052}
    ports:
      - "127.0.0.1:50051:50051"
    volumes:
      - btexec-db:/var/lib/btexec
    depends_on:
      skills-basic:
        condition: service_healthy
      skills-robot:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "btexec", "health"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
    restart: unless-stopped

volumes:
  btexec-db:
