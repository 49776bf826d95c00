"""Two Ray nodes on one machine (`ray.cluster_utils.Cluster`, token authentication on)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import ray
from ray.cluster_utils import Cluster

from common.config import Config
from common.variants import get_variant
from distributed.ray_runner import RayRunner

pytestmark = pytest.mark.slow


def test_actors_land_on_both_nodes_and_both_feed_the_learner(smoke_cfg: Config, tmp_path: Path) -> None:
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address, configure_logging=False)
        cfg = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, online_steps=200))
        runner = RayRunner(cfg, get_variant("mcts-dqn-online-ego"), tmp_path, num_actors=2, progress=False)
        runner.run()
        nodes = {r["node"] for r in runner.reports.values()}
        assert len(nodes) == 2 and len(ray.nodes()) == 2
        assert set(runner.status["accepted_by_actor"]) == {0, 1}
        # the learner sits on the driver's node, so the checkpoint is in the run directory here
        assert (tmp_path / "checkpoints" / "last.pt").is_file()
    finally:
        ray.shutdown()
        cluster.shutdown()
