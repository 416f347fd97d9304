# TEDi Stream: two server replicas behind nginx, which terminates TLS (docs/deploy.md). From
# the repository root:
#
#   export TEDI_API_KEY=$(openssl rand -hex 24) TEDI_ADMIN_KEY=$(openssl rand -hex 24)
#   export TEDI_TLS_DIR=/path/to/certs      # tls.crt and tls.key (docs/deploy.md, 4.4)
#   docker compose -f docker/compose.yaml up -d --build        # https://localhost:8443
#   docker compose -f docker/compose.yaml exec replica-a tedi-drain --to http://replica-b:8000
#
# Nothing starts without the two keys and the certificate folder. nginx publishes on
# 127.0.0.1 only unless TEDI_BIND says otherwise (TEDI_BIND=0.0.0.0 serves other machines).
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
  volumes:
    - tedi-state:/var/lib/tedi/state

x-replica-env: &replica-env
  TEDI_API_KEY: ${TEDI_API_KEY:?set TEDI_API_KEY, the key clients send to create sessions (X-API-Key), e.g. the output of openssl rand -hex 24}
  TEDI_ADMIN_KEY: ${TEDI_ADMIN_KEY:?set TEDI_ADMIN_KEY, the same for every replica (tedi-drain), e.g. the output of openssl rand -hex 24}
  TEDI_MAX_SESSIONS: ${TEDI_MAX_SESSIONS:-8}
  TEDI_THREADS: ${TEDI_THREADS:-1}
  TEDI_DEVICE: ${TEDI_DEVICE:-auto}
  # Both replicas write their sessions to one shared folder, so that when one crashes the
  # other adopts its sessions and their clients resume (docs/reliability.md, 9).
  TEDI_STATE_DIR: /var/lib/tedi/state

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
      - ./nginx-internal.conf:/etc/nginx/nginx-internal.conf:ro
      - ${TEDI_TLS_DIR:?set TEDI_TLS_DIR, a folder with tls.crt and tls.key (docs/deploy.md, 4.4)}:/etc/nginx/certs:ro
    ports:
      - "${TEDI_BIND:-127.0.0.1}:${TEDI_HTTPS_PORT:-8443}:443"
      - "${TEDI_BIND:-127.0.0.1}:${TEDI_HTTP_PORT:-8080}:80"  # answers 403: use https
    restart: unless-stopped
    depends_on:
      replica-a:
        condition: service_healthy
      replica-b:
        condition: service_healthy

volumes:
  tedi-state:  # the replicas' session snapshots (TEDI_STATE_DIR)
