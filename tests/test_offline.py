"""Offline dataset (shards, reuse, corruption) and offline training, end to end on the smoke config."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from actors.dataset import log_offline_dataset
from common.config import Config
from distributed.offline import main as offline_main
from learner.checkpoint import load_checkpoint
from learner.dataset import DatasetError, OfflineDataset
from learner.models.decoder import GMMDecoder
from learner.models.networks import Networks
from learner.offline import evaluate_offline, offline_losses


@pytest.fixture(scope="module")
def dataset(smoke_cfg: Config, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data")
    log_offline_dataset(smoke_cfg, out, progress=False)
    return out


def test_the_manifest_describes_the_shards(dataset: Path, smoke_cfg: Config) -> None:
    meta = json.loads((dataset / "manifest.json").read_text())
    o = smoke_cfg.observation
    assert meta["fields"]["agents"]["shape"] == [o.num_agents, o.history_steps, 8]
    assert meta["fields"]["futures"] == {"shape": [o.num_agents, o.future_steps, 2], "dtype": "float32"}
    assert meta["samples"] == sum(s["samples"] for s in meta["shards"]) > 0
    data = OfflineDataset(dataset)
    assert len(data) == meta["samples"]
    batch = data.batch(data.split(0.25, 0)[0][:3])
    assert batch["rel_pose"].shape == (3, o.num_agents + o.num_polylines, o.num_agents + o.num_polylines, 3)
    # the ego's own future is known in hindsight wherever the episode continues
    assert batch["futures_valid"][:, 0].any()


def test_a_rerun_reuses_existing_shards(dataset: Path, smoke_cfg: Config) -> None:
    shard, manifest = dataset / "shard_00000.npz", dataset / "manifest.json"
    stamps = shard.stat().st_mtime_ns, manifest.stat().st_mtime_ns
    log_offline_dataset(smoke_cfg, dataset, progress=False)
    # a complete dataset is read-only to a rerun, so trainers can share one folder
    assert (shard.stat().st_mtime_ns, manifest.stat().st_mtime_ns) == stamps
    assert not list(dataset.glob(".*tmp*"))


def test_the_split_is_by_episode(dataset: Path) -> None:
    data = OfflineDataset(dataset)
    train, val = data.split(0.25, seed=0)
    assert len(train) and len(val)
    assert not set(data.data["episode"][train]) & set(data.data["episode"][val])


def test_validation_metrics_pool_over_the_split_not_over_batches(dataset: Path, smoke_cfg: Config) -> None:
    # minADE is a mean over agents, off-road a fraction of points: a batch of few agents must not
    # weigh like a crowded one, so the batch size changes nothing but the losses' rounding
    data = OfflineDataset(dataset)
    index = np.arange(len(data))
    net = Networks(smoke_cfg)
    one, whole = (evaluate_offline(net, data, index, size, 0.1) for size in (1, len(index)))
    agents = data.batch(index)["agents_mask"][:, 1:, -1].sum(1)
    assert len(set(agents.tolist())) > 1  # samples of different crowding, else the check is empty
    for key in ("minADE", "cv_minADE", "ml_second_diff", "gt_second_diff", "ml_offroad"):
        assert one[key] == pytest.approx(whole[key], rel=1e-5), key


def test_modes_on_their_anchors_train(dataset: Path, smoke_cfg: Config) -> None:
    # on real episodes: with no residual every mode is its anchor, and the losses reach the decoder
    data = OfflineDataset(dataset)
    batch = data.batch(np.arange(min(len(data), 64)))
    net = Networks(smoke_cfg)
    assert isinstance(net.decoder, GMMDecoder) and isinstance(last := net.decoder.traj[-1], torch.nn.Linear)
    torch.nn.init.zeros_(last.weight)
    torch.nn.init.zeros_(last.bias)
    losses, others = offline_losses(net, batch)
    losses["loss"].backward()
    assert torch.isfinite(losses["loss"]) and last.weight.grad is not None and last.weight.grad.abs().sum() > 0
    path = torch.einsum("tk,bakc->batc", net.decoder.basis.anchor_weights, net.anchors(batch)[:, 1:, 0])
    torch.testing.assert_close(others.mean[:, :, 0], path)


def test_a_corrupt_shard_is_named(dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in dataset.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    shard = copy / "shard_00000.npz"
    raw = bytearray(shard.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"shard .*shard_00000\.npz is corrupt"):
        OfflineDataset(copy)
    shard.unlink()
    with pytest.raises(DatasetError, match="is missing"):
        OfflineDataset(copy)
    with pytest.raises(DatasetError, match="not a dataset directory"):
        OfflineDataset(tmp_path)


def test_a_dataset_of_another_config_is_not_mixed_in(dataset: Path, smoke_cfg: Config) -> None:

    other = dataclasses.replace(smoke_cfg, training=dataclasses.replace(smoke_cfg.training, offline_stride=2))
    with pytest.raises(ValueError, match="another config"):
        log_offline_dataset(other, dataset, progress=False)


def test_offline_cli_trains_and_checkpoints(
    smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = smoke_args
    assert offline_main([*args, "--set", "training.offline_epochs=2", "--out", str(tmp_path), "--no-progress"]) == 0
    last = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert last.state["epoch"] == 1 and (tmp_path / "checkpoints" / "epoch_002.pt").is_file()
    assert any((tmp_path / "tb").iterdir())
    # resuming a finished run trains nothing more and keeps the last checkpoint
    assert offline_main([*args, "--set", "training.offline_epochs=2", "--out", str(tmp_path), "--no-progress"]) == 0
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt").state["step"] == last.state["step"]
    # the last checkpoint's validation metrics, with constant velocity's on the same samples
    assert offline_main([*args, "--out", str(tmp_path), "--validate"]) == 0
    val = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert val["minADE"] == pytest.approx(last.state["val"]["minADE"]) and val["cv_minADE"] > 0


def test_f_rho_is_pre_trained_on_another_checkpoints_offline_model(smoke_args: list[str], tmp_path: Path) -> None:
    base = tmp_path / "base"
    assert offline_main([*smoke_args, "--set", "training.offline_epochs=1", "--out", str(base), "--no-progress"]) == 0
    given = load_checkpoint(base / "checkpoints" / "last.pt")
    out = tmp_path / "new"
    model = ["--offline-model", str(base / "checkpoints" / "last.pt")]
    assert offline_main([*smoke_args, "--out", str(out), *model, "--no-progress"]) == 2  # only with --belief-only
    assert offline_main([*smoke_args, "--out", str(out), "--belief-only", *model, "--no-progress"]) == 0
    made = load_checkpoint(out / "checkpoints" / "pretrained.pt", expect=given.config)
    assert len(made.state["belief_pretrain"]) == 2  # validated before training and after its one epoch
    for k, v in made.model.items():
        if not k.startswith("belief."):  # every other network is the given offline model's
            torch.testing.assert_close(v, given.model[k])
