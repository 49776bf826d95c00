# One head and a scalable worker service on one Docker host, on a private network (no ports are
# published). From the repository root:
#   ray get-auth-token --generate > docker/ray_token   (once; keep it out of version control)
#   docker compose -f docker/compose.yaml up -d --build --scale worker=2
#   docker compose -f docker/compose.yaml exec head \
#       python -m distributed.launch --config configs/default.yaml --address auto --num-actors 4 --out runs/NAME
# Runs land in ./runs on the host (the learner lives on the head).
x-node: &node
  image: belief-mcts:latest
  environment:
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN_PATH: /run/secrets/ray_token
    RAY_HEAD: head:6379
  secrets: [ray_token]
  shm_size: 2gb  # Ray's object store lives in /dev/shm
  networks: [ray]

services:
  head:
    <<: *node
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["head"]
    volumes:
      - ../runs:/app/runs
  worker:
    <<: *node
    command: ["worker"]
    depends_on: [head]

secrets:
  ray_token:
    file: ./ray_token

networks:
  ray:
    internal: true  # containers reach each other, nothing outside reaches them
