"""Joining a Ray cluster, or starting a private one on this machine."""

from __future__ import annotations

import os

import ray


def connect(address: str | None, num_cpus: int | None = None) -> None:
    """`address` None: a fresh local Ray (no dashboard) with `num_cpus` CPUs; else join that cluster."""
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
