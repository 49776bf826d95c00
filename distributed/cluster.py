"""Joining a Ray cluster, or starting a private one on this machine, with token authentication.

Token authentication is on unless the environment says otherwise (`RAY_AUTH_MODE`): a local Ray
generates its token (in ~/.ray/auth_token); joining a cluster needs that cluster's token, from
`RAY_AUTH_TOKEN`, the file `RAY_AUTH_TOKEN_PATH` names, or ~/.ray/auth_token. The dashboard of a
Ray started here is off.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


def connect(address: str | None, num_cpus: int | None = None) -> None:
    """`address` None: a fresh local Ray (no dashboard) with `num_cpus` CPUs; else join that cluster."""
    import ray  # here, so a command that runs in this process imports no Ray

    os.environ.setdefault("RAY_AUTH_MODE", "token")
    if address is None:
        ray.init(
            address="local",
            num_cpus=num_cpus or os.cpu_count() or 1,
            include_dashboard=False,
            log_to_driver=True,
            configure_logging=False,
        )
    else:
        ray.init(address=address, log_to_driver=True, configure_logging=False)


@contextmanager
def connected(num_actors: int, address: str | None) -> Iterator[None]:
    """Ray for the duration of a command that fans out over `num_actors` actors (`connect(address)`,
    then `ray.shutdown`); nothing for 0, so a command that runs in this process never starts Ray."""
    if num_actors <= 0:
        yield
        return
    import ray

    connect(address, None)
    try:
        yield
    finally:
        ray.shutdown()
