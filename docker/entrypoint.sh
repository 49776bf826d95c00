#!/bin/sh
# head   : start the Ray head of this cluster and keep it in the foreground
# worker : join the head at $RAY_HEAD (default head:6379) and stay in the foreground
# other  : run the command as given (python -m distributed.launch ..., python -m distributed.evaluate ...)
# Token authentication is on unless the caller says otherwise; the token comes from
# $RAY_AUTH_TOKEN_PATH (compose mounts it as a secret). Ray refuses to start if that file is missing.
set -eu
export RAY_AUTH_MODE="${RAY_AUTH_MODE:-token}"
cpus="${RAY_NUM_CPUS:-$(nproc)}"
case "${1:-}" in
  head)
    shift
    exec ray start --head --port=6379 --num-cpus="$cpus" --include-dashboard=false --disable-usage-stats --block "$@"
    ;;
  worker)
    shift
    exec ray start --address="${RAY_HEAD:-head:6379}" --num-cpus="$cpus" --disable-usage-stats --block "$@"
    ;;
  *)
    exec "$@"
    ;;
esac
