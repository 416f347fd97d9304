# The replicas on NVIDIA GPUs: the CUDA build of torch in the image, one GPU per replica.
# Needs the NVIDIA driver and container toolkit on the host (docs/deploy.md):
#
#   export TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 TEDI_IMAGE_TAG=cuda
#   docker compose -f docker/compose.yaml -f docker/compose.gpu.yaml up -d --build
#
# TEDI_DEVICE stays auto: a replica that sees no GPU falls back to the CPU (its /livez
# says which device it runs on). One GPU per replica; on a one-GPU box give both "0" or run
# one replica (its engine batches every session into one forward pass anyway).

services:
  replica-a:
    environment:
      TEDI_MAX_SESSIONS: ${TEDI_MAX_SESSIONS:-64}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["0"]
              capabilities: [gpu]

  replica-b:
    environment:
      TEDI_MAX_SESSIONS: ${TEDI_MAX_SESSIONS:-64}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["1"]
              capabilities: [gpu]
