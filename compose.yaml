# btexec: the executive (with the PyBullet world), the example skill servers and the web view
# (http://127.0.0.1:8080), all over TLS.
#
#   make compose-secrets                 (once: a dev CA, certificates and tokens in var/compose)
#   make image && docker compose up      (or podman-compose up; images from `make image`)
#   BTEXEC_CA_CERT=var/compose/ca.pem BTEXEC_TOKEN=<a token it printed> \
#       btexec skills --address localhost:50051
#
# Certificates, keys and tokens are compose secrets read from var/compose (gitignored), never
# baked into the images: each service sees only the files it needs under /run/secrets.
# - The executive serves TLS with tokens (--tokens: hashes only) and dials the skill servers
#   over TLS, presenting the shared executive token (executive_token).
# - Skill servers serve TLS and run ExecuteSkill only for that token (they hold its SHA-256).
# - The robot skill server reaches the executive's world over TLS with its own token
#   (principal dev-skills, operator role).
# - Health checks speak TLS, trusting the CA (BTEXEC_CA_CERT); health needs no token.
# Rotate tokens: edit var/compose/tokens, then `docker compose kill -s HUP executive`.
#
# The record (SQLite) is kept in the named volume btexec-db across restarts. The executive
# starts once its skill servers are healthy. basic and robot offer some skills under the same
# ids (estimate_pose, dio_read_input, enable_motion), so the executive registers one of them:
# basic by default, BTEXEC_SKILL_SERVERS=skills-robot:50053 for the robot cell.

x-skill-env: &skill-env
  BTEXEC_SKILLS_TLS_CERT: /run/secrets/server_pem
  BTEXEC_SKILLS_TLS_KEY: /run/secrets/server_key
  BTEXEC_SKILLS_EXECUTIVE_TOKEN_HASH: /run/secrets/executive_token_sha256
  # The health probe (python -m btexec.skills.health) trusts this CA.
  BTEXEC_CA_CERT: /run/secrets/ca_pem

x-skill-server: &skill-server
  image: localhost/btexec-skill-server:latest
  build:
    context: .
    target: skill-server
  restart: unless-stopped
  healthcheck:
    test: ["CMD", "python", "-m", "btexec.skills.health"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 10s

services:
  skills-basic:
    <<: *skill-server
    command: ["python", "examples/skills/basic.py", "--listen", "0.0.0.0:50052"]
    environment:
      <<: *skill-env
      SKILL_SERVER_PORT: "50052"
    secrets: [ca_pem, server_pem, server_key, executive_token_sha256]

  skills-robot:
    <<: *skill-server
    command: ["python", "examples/skills/robot.py", "--listen", "0.0.0.0:50053"]
    environment:
      <<: *skill-env
      SKILL_SERVER_PORT: "50053"
      BTEXEC_SKILLS_WORLD_TLS_CA: /run/secrets/ca_pem
      BTEXEC_SKILLS_WORLD_TOKEN_FILE: /run/secrets/skills_token
    secrets: [ca_pem, server_pem, server_key, executive_token_sha256, skills_token]

  executive:
    image: localhost/btexec-executive:latest
    build:
      context: .
      target: executive
    command: ["serve"]
    environment:
      BTEXEC_LISTEN: 0.0.0.0:50051
      BTEXEC_TLS_CERT: /run/secrets/server_pem
      BTEXEC_TLS_KEY: /run/secrets/server_key
      BTEXEC_TOKENS: /run/secrets/tokens
      BTEXEC_SKILL_TLS_CA: /run/secrets/ca_pem
      BTEXEC_SKILL_TOKEN_FILE: /run/secrets/executive_token
      # `btexec health` (the health check) and the CLI inside the container trust this CA.
      BTEXEC_CA_CERT: /run/secrets/ca_pem
      # Skill servers reach the in-process world here (not at 0.0.0.0); the server
      # certificate names executive (make compose-secrets).
      BTEXEC_ADVERTISE: executive:50051
      BTEXEC_ADDRESS: 127.0.0.1:50051
      BTEXEC_DB: /var/lib/btexec/btexec.db
      BTEXEC_SKILL_SERVERS: ${BTEXEC_SKILL_SERVERS:-skills-basic:50052}
    secrets: [ca_pem, server_pem, server_key, tokens, executive_token]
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

  # The web frontend (docs/web.md): a gRPC client of the executive over TLS; each person
  # signs in with their own token in the page. Published on the host's loopback only.
  web:
    image: localhost/btexec-executive:latest
    build:
      context: .
      target: executive
    command: ["web", "--listen", "0.0.0.0:8080", "--executive", "executive:50051"]
    environment:
      BTEXEC_CA_CERT: /run/secrets/ca_pem
    secrets: [ca_pem]
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      executive:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8080/', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s
    restart: unless-stopped

# Written by `make compose-secrets` (btexec dev-certs var/compose --host executive ...).
secrets:
  ca_pem:
    file: var/compose/ca.pem
  server_pem:
    file: var/compose/server.pem
  server_key:
    file: var/compose/server.key
  tokens:
    file: var/compose/tokens
  executive_token:
    file: var/compose/executive.token
  executive_token_sha256:
    file: var/compose/executive.token.sha256
  skills_token:
    file: var/compose/skills.token

volumes:
  btexec-db:
