from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from common.config import Config
from common.loading import load_config

ROOT = Path(__file__).resolve().parent.parent

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs two workers on two cores: one torch thread each, not two each
    import torch

    torch.set_num_threads(1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under pytest-xdist (`make test`: -n 2 --dist loadgroup --no-loadscope-reorder) every test that
    joins the session's Ray cluster runs on one worker, so one cluster serves them all, and they go
    first: the longest group, and mostly waiting on Ray's processes while the other worker runs the
    rest. Every other file's tests stay together on one worker, so module fixtures are built once."""

    def on_ray(item: pytest.Item) -> bool:
        return "ray_cluster" in getattr(item, "fixturenames", ())

    for item in items:
        if on_ray(item):
            item.add_marker(pytest.mark.xdist_group("ray"))
    items.sort(key=lambda item: not on_ray(item))  # stable: the rest keeps its order


@pytest.fixture(scope="session")
def smoke_cfg(tmp_path_factory: pytest.TempPathFactory) -> Config:
    """The smoke config with its expert cache in a per-session temporary folder."""
    cache = tmp_path_factory.mktemp("cache")
    return load_config(ROOT / "configs" / "smoke.yaml", [f"scenario.cache_dir={cache}"])


@pytest.fixture(scope="session")
def smoke_args(smoke_cfg: Config) -> list[str]:
    """Command-line arguments that select the smoke config with the session's expert cache."""
    return [
        "--config",
        str(ROOT / "configs" / "smoke.yaml"),
        "--set",
        f"scenario.cache_dir={smoke_cfg.scenario.cache_dir}",
    ]


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[Any]:
    """One Ray of two nodes on this machine (1 CPU each, token authentication on, no dashboard) that the
    Ray tests join by its `address`, in this process or from a command: starting a Ray costs seconds."""
    from ray.cluster_utils import Cluster

    os.environ.setdefault("RAY_AUTH_MODE", "token")  # as distributed.cluster.connect does
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        yield cluster
    finally:
        cluster.shutdown()
