# TEDi Stream: two server replicas behind nginx (docs/deploy.md). From the repository root:
#
#   export TEDI_ADMIN_KEY=$(python3 -c "import secrets; print(secrets.token_hex(16))")
#   docker compose -f docker/compose.yaml up -d --build        # http://localhost:8080
#   docker compose -f docker/compose.yaml exec replica-a tedi-drain --to http://replica-b:8000
#
# Each replica has its own tag (TEDI_REPLICA): its session ids start with it, and nginx.conf
# maps the tag to that replica with the other one as backup. A third replica is one more
# service here (TEDI_REPLICA: c) and three lines in nginx.conf. On a GPU box add
# docker/compose.gpu.yaml (see there).

name: tedi-stream

x-replica: &replica
  image: tedi-stream:${TEDI_IMAGE_TAG:-cpu}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      TORCH_INDEX_URL: ${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}
  restart: unless-stopped
  stop_grace_period: 30s
  expose:
    - "8000"

x-replica-env: &replica-env
  TEDI_ADMIN_KEY: ${TEDI_ADMIN_KEY:?set TEDI_ADMIN_KEY, the same for every replica}
  TEDI_MAX_SESSIONS: ${TEDI_MAX_SESSIONS:-8}
  TEDI_THREADS: ${TEDI_THREADS:-1}
  TEDI_DEVICE: ${TEDI_DEVICE:-auto}

services:
  replica-a:
    <<: *replica
    environment:
      <<: *replica-env
      TEDI_REPLICA: a

  replica-b:
    <<: *replica
    environment:
      <<: *replica-env
      TEDI_REPLICA: b

  nginx:
    image: nginx:1.27-alpine
    # The prefix holds nginx's temporary files (nginx.conf names them relative to it).
    command: ["nginx", "-p", "/var/cache/nginx/", "-c", "/etc/nginx/nginx.conf", "-g", "daemon off;"]
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "${TEDI_PUBLIC_PORT:-8080}:8080"
    restart: unless-stopped
    depends_on:
      replica-a:
        condition: service_healthy
      replica-b:
        condition: service_healthy
