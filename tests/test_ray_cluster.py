"""Two Ray nodes on one machine (the session's `ray.cluster_utils.Cluster`, token authentication on)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import ray

from common.config import Config
from common.variants import get_variant
from distributed.ray_runner import RayRunner

pytestmark = pytest.mark.slow


def test_actors_land_on_both_nodes_and_both_feed_the_learner(
    ray_cluster: Any, smoke_cfg: Config, tmp_path: Path
) -> None:
    try:
        ray.init(address=ray_cluster.address, configure_logging=False)
        cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, online_steps=100_000))
        runner = RayRunner(cfg, get_variant("mcts-dqn-online-ego"), tmp_path, num_actors=2, progress=False)

        def stop_when_both_fed(r: RayRunner, status: dict[str, Any]) -> None:
            if len(status["accepted_by_actor"]) == 2:
                r.request_stop()

        runner.run(on_status=stop_when_both_fed)
        nodes = {r["node"] for r in runner.reports.values()}
        assert len(nodes) == 2 and len(ray.nodes()) == 2
        assert set(runner.status["accepted_by_actor"]) == {0, 1}
        # the learner sits on the driver's node, so the checkpoint is in the run directory here
        assert (tmp_path / "checkpoints" / "last.pt").is_file()
    finally:
        ray.shutdown()


DRIVER = """
import sys, ray
try:
    ray.init(address=sys.argv[1], configure_logging=False)
    print("connected", ray.get(ray.remote(lambda: 41 + 1).remote()))
except Exception as exc:
    print("refused", type(exc).__name__, str(exc)[:200])
"""


def test_a_driver_without_the_token_is_refused(ray_cluster: Any) -> None:
    env = {**os.environ, "RAY_AUTH_MODE": "token"}

    def drive(extra: dict[str, str]) -> str:
        out = subprocess.run(
            [sys.executable, "-c", DRIVER, ray_cluster.address],
            env={**env, **extra},
            capture_output=True,
            text=True,
            timeout=120,
        )
        return out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr[-500:]

    assert drive({"RAY_AUTH_TOKEN": "0" * 32}).startswith("refused AuthenticationError")
    assert drive({}) == "connected 42"  # the cluster's token, from its default file
