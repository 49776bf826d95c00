"""Networks, GMM loss, checkpoints."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from common.config import Config
from common.loading import load_config
from learner import checkpoint
from learner.checkpoint import FORMAT_VERSION, Checkpoint, CheckpointError, load_checkpoint, load_part, save_checkpoint
from learner.losses import gmm_loss, positive_mode
from learner.models.anchor import anchor_times, constant_velocity_anchor
from learner.models.decoder import RESIDUAL_SCALE, TrajectoryBasis
from learner.models.encoder import QueryCentricAttention, naive_attention
from learner.models.gmm import GMMOutput
from learner.models.networks import Networks, relative_poses_torch
from tests.conftest import ROOT

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config(ROOT / "configs" / "smoke.yaml")


def make_batch(cfg: Config, b: int = 2, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    o = cfg.observation
    poses = torch.randn(b, o.num_agents + o.num_polylines, 3, generator=g) * torch.tensor([20.0, 20.0, 1.0])
    return {
        "agents": torch.randn(b, o.num_agents, o.history_steps, 8, generator=g),
        "agents_mask": torch.ones(b, o.num_agents, o.history_steps, dtype=torch.bool),
        "polylines": torch.randn(b, o.num_polylines, o.waypoints, 6, generator=g),
        "polylines_mask": torch.ones(b, o.num_polylines, o.waypoints, dtype=torch.bool),
        "rel_pose": relative_poses_torch(poses),
    }


def test_output_shapes(cfg: Config) -> None:
    net = Networks(cfg)
    batch = make_batch(cfg)
    z, mask = net.encode(batch)
    o, m = cfg.observation, cfg.model
    assert z.shape == (2, o.num_agents + o.num_polylines, m.hidden_dim) and mask.all()
    others, ego, _ = net.predict_offline(batch)
    assert others.mean.shape == (2, o.num_agents - 1, m.modes, o.future_steps, 2)
    assert ego.mean.shape == (2, 1, m.modes, o.future_steps, 2)
    assert (others.sigma > 0).all()
    torch.testing.assert_close(others.probs.sum(-1), torch.ones(2, o.num_agents - 1))
    assert net.q.q1(z[:, 0]).shape == (2, m.num_actions)


def test_fast_attention_equals_the_direct_formula(cfg: Config) -> None:
    encoder = Networks(cfg).encoder
    layer, pe_out = encoder.layers[0], encoder.pe[2]
    assert isinstance(layer, QueryCentricAttention) and isinstance(pe_out, torch.nn.Linear)
    x = torch.randn(2, 7, cfg.model.hidden_dim)
    g = torch.relu(torch.randn(2, 7, 7, pe_out.in_features))
    e = pe_out(g)  # what the direct formula uses: the full T x T x D pair encodings
    mask = torch.tensor([[1, 1, 1, 0, 1, 0, 1], [1, 0, 1, 1, 1, 1, 1]], dtype=torch.bool)
    fast = layer.attend(x, g, pe_out, mask)
    torch.testing.assert_close(fast, naive_attention(layer, x, e, mask), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("histories", ["gaps", "complete"])
def test_the_agent_gru_equals_masked_cell_steps(cfg: Config, histories: str) -> None:
    """Histories with gaps, late appearances and an agent never seen: invalid steps hold the state;
    and every agent seen at every step, where no step needs moving."""
    enc = Networks(cfg).encoder
    g = torch.Generator().manual_seed(3)
    agents = torch.randn(2, 5, 7, 8, generator=g)
    mask = torch.rand(2, 5, 7, generator=g) > 0.4
    mask[0, 0] = False  # never seen
    mask[1, 1] = torch.tensor([0, 0, 1, 0, 0, 1, 1], dtype=torch.bool)  # a gap after it appears
    if histories == "complete":
        mask[:] = True
    h = torch.zeros(10, cfg.model.hidden_dim)
    x, m = enc.agent_in(agents.reshape(10, 7, 8)), mask.reshape(10, 7, 1)
    for step in range(7):
        h = torch.where(m[:, step], enc.agent_gru(x[:, step], h), h)
    torch.testing.assert_close(enc.encode_agents(agents, mask), h.view(2, 5, -1), atol=1e-5, rtol=1e-5)
    assert enc.encode_agents(agents, mask)[0, 0].any() == (histories == "complete")


def test_a_masked_token_changes_nothing(cfg: Config) -> None:
    net = Networks(cfg).eval()
    batch = make_batch(cfg)
    batch["agents_mask"][:, 3] = False  # agent 3 absent
    batch["polylines_mask"][:, 5] = False  # polyline 5 absent
    z, mask = net.encode(batch)
    poked = {k: v.clone() for k, v in batch.items()}
    poked["agents"][:, 3] = 99.0
    poked["polylines"][:, 5] = -99.0
    na = cfg.observation.num_agents
    poked["rel_pose"][:, 3, :] = 7.0
    poked["rel_pose"][:, :, na + 5] = 7.0
    z2, _ = net.encode(poked)
    torch.testing.assert_close(z2, z)
    assert not z[:, 3].any() and not z[:, na + 5].any()


def test_agents_are_permutation_equivariant(cfg: Config) -> None:
    net = Networks(cfg).eval()
    batch = make_batch(cfg)
    na = cfg.observation.num_agents
    perm = torch.arange(na + cfg.observation.num_polylines)
    perm[1:na] = torch.flip(perm[1:na], [0])  # reverse the non-ego agents
    shuffled = dict(batch)
    shuffled["agents"] = batch["agents"][:, perm[:na]]
    shuffled["agents_mask"] = batch["agents_mask"][:, perm[:na]]
    shuffled["rel_pose"] = batch["rel_pose"][:, perm][:, :, perm]
    z, _ = net.encode(batch)
    z2, _ = net.encode(shuffled)
    torch.testing.assert_close(z2, z[:, perm], atol=1e-5, rtol=1e-5)


def test_the_gmm_loss_picks_the_closest_mode() -> None:
    target = torch.zeros(1, 4, 2)
    mean = torch.stack([torch.full((4, 2), 3.0), torch.full((4, 2), 0.1), torch.full((4, 2), -2.0)])[None]
    valid = torch.ones(1, 4, dtype=torch.bool)
    assert positive_mode(mean, target, valid).item() == 1
    pred = GMMOutput(mean, torch.ones_like(mean), torch.zeros(1, 3))
    loss, best = gmm_loss(pred, target, valid)
    assert best.item() == 1
    # the paper's formula on mode 1: per step log 1 + log 1 + 0.5 (0.1^2 + 0.1^2), minus log(1/3)
    assert loss.item() == pytest.approx(0.5 * 0.02 + torch.log(torch.tensor(3.0)).item(), rel=1e-5)
    # steps marked invalid are ignored, including for the choice of mode
    valid2 = torch.tensor([[True, False, False, False]])
    mean2 = mean.clone()
    mean2[0, 2, 1:] = 100.0
    mean2[0, 2, 0] = 0.0
    assert positive_mode(mean2, target, valid2).item() == 2


def test_the_loss_decreases_on_a_tiny_overfit_batch(cfg: Config) -> None:
    torch.manual_seed(0)
    net = Networks(cfg)
    batch = make_batch(cfg, b=4)
    o = cfg.observation
    target = torch.cumsum(torch.rand(4, o.num_agents, o.future_steps, 2), dim=2)
    valid = torch.ones(4, o.num_agents, o.future_steps, dtype=torch.bool)
    opt = torch.optim.AdamW([*net.encoder.parameters(), *net.decoder.parameters()], lr=3e-3)
    losses = []
    for _ in range(60):
        others, _, _ = net.predict_offline(batch)
        loss, _ = gmm_loss(others, target[:, 1:], valid[:, 1:])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_target_networks_follow_by_polyak_averaging(cfg: Config) -> None:
    q = Networks(cfg).q
    before = [p.clone() for p in q.q1_target.parameters()]
    with torch.no_grad():
        for p in q.q1.parameters():
            p.add_(1.0)
    q.soft_update(0.25)
    for b, t, online in zip(before, q.q1_target.parameters(), q.q1.parameters(), strict=True):
        torch.testing.assert_close(t, 0.75 * b + 0.25 * online)
    assert not any(p.requires_grad for p in q.q1_target.parameters())


# ---- checkpoints ------------------------------------------------------------------------------------


def test_checkpoint_round_trip(cfg: Config, tmp_path: Path) -> None:
    net = Networks(cfg)
    opt = torch.optim.Adam(net.parameters())
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(cfg, net.state_dict(), opt.state_dict(), {"epoch": 3}), steps=42)
    ck = load_checkpoint(path, expect=cfg)
    assert ck.config == cfg and ck.state["epoch"] == 3 and ck.metadata["steps"] == 42
    assert "git_commit" in ck.metadata and "time" in ck.metadata
    restored = Networks(cfg)
    restored.load_state_dict(ck.model)
    for a, b in zip(net.state_dict().values(), restored.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_a_checkpoint_for_another_model_size_says_which_tensor(cfg: Config, tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(cfg, Networks(cfg).state_dict()))
    other = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, modes=cfg.model.modes + 1))
    with pytest.raises(CheckpointError, match=r"'decoder\.traj\.\d\.weight' has shape .* in the checkpoint but"):
        load_checkpoint(path, expect=other)


def test_a_stored_config_older_than_a_key_reads_what_it_meant_not_todays_default(
    cfg: Config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a checkpoint from before `model.lane_refinement` decodes without it, whatever the default
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(cfg, {}))
    raw = torch.load(path, weights_only=True)
    del raw["config"]["model"]["lane_refinement"]
    torch.save(raw, path)
    assert load_checkpoint(path).config.model.lane_refinement == 0
    monkeypatch.setattr(checkpoint, "MEANT_BEFORE", {("model", "lane_refinement"): 2})
    assert load_checkpoint(path).config.model.lane_refinement == 2
    refined = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lane_refinement=1))
    save_checkpoint(path, Checkpoint(refined, {}))
    assert load_checkpoint(path).config.model.lane_refinement == 1  # a stored key is kept


@pytest.mark.parametrize(
    ("section", "key", "value", "refused"),
    [
        ("model", "anchor", "constant_velocity", False),
        ("model", "anchor", "mixed", True),
        ("training", "offline_offroad_weight", 0.0, False),
        ("training", "offline_offroad_weight", 1.0, False),  # trained otherwise, but the same networks
        ("distributed", "weight_sync", "episode", False),
    ],
)
def test_a_stored_config_with_a_removed_key_reads_only_the_value_that_remains(
    cfg: Config, tmp_path: Path, section: str, key: str, value: object, refused: bool
) -> None:
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(cfg, {}))
    raw = torch.load(path, weights_only=True)
    raw["config"][section][key] = value
    torch.save(raw, path)
    if refused:
        with pytest.raises(CheckpointError, match=rf"c\.pt: its stored config has {section}\.{key}=.*removed"):
            load_checkpoint(path)
    else:
        assert load_checkpoint(path).config == cfg


@pytest.mark.parametrize(
    ("version", "says"),
    [(FORMAT_VERSION + 1, r"\d+$"), (1, "f_rho is the residual .* retrain it")],
)
def test_a_checkpoint_of_another_format_version_is_refused(
    cfg: Config, tmp_path: Path, version: int, says: str
) -> None:
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(cfg, Networks(cfg).state_dict()))
    raw = torch.load(path, weights_only=True)
    raw["format_version"] = version  # 1: the residual-belief, per-step-decoder format of earlier releases
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match=f"format version {version}, this code reads version .*{says}"):
        load_checkpoint(path)


def test_a_corrupt_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    path.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="unreadable or corrupt|refused to load"):
        load_checkpoint(path)


class Boom:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, ("open(__import__('os').environ['BOOM_FILE'], 'w').write('ran')",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "ran.txt"
    monkeypatch.setenv("BOOM_FILE", str(marker))
    path = tmp_path / "evil.pt"
    torch.save({"format_version": FORMAT_VERSION, "payload": Boom()}, path)
    with pytest.raises(CheckpointError, match="refused to load"):
        load_checkpoint(path)
    assert not marker.exists()


def test_export_keeps_the_weights_and_halves_the_size(cfg: Config, tmp_path: Path) -> None:
    from learner.export import export

    net = Networks(cfg)
    src = tmp_path / "full.pt"
    save_checkpoint(
        src, Checkpoint(cfg, net.state_dict(), torch.optim.Adam(net.parameters()).state_dict(), {"epoch": 1})
    )
    dst = tmp_path / "small.pt"
    export(src, dst, half=True)
    assert dst.stat().st_size < 0.6 * src.stat().st_size
    restored = Networks(cfg)
    restored.load_state_dict(load_checkpoint(dst, expect=cfg).model)  # float16 is loaded into float32
    for a, b in zip(net.state_dict().values(), restored.state_dict().values(), strict=True):
        torch.testing.assert_close(b, a, atol=2e-3, rtol=2e-3)
        assert b.dtype == a.dtype


@pytest.mark.parametrize(
    ("override", "error"),
    [("model.offroad_prior=2.5", None), ("model.modes=4", "may set only"), ("model.offroad_prior=-1", "offroad_prior")],
)
def test_an_export_sets_only_what_no_network_learns(
    cfg: Config, tmp_path: Path, override: str, error: str | None
) -> None:
    """The exported model runs under the map prior's weight wherever a run leaves it unset; a key
    the weights depend on, or an out-of-range value, is refused and writes nothing."""
    from common.config import ConfigError
    from common.loading import load_config_for
    from learner.export import export

    src, dst = tmp_path / "full.pt", tmp_path / "small.pt"
    save_checkpoint(src, Checkpoint(cfg, Networks(cfg).state_dict()))
    if error:
        with pytest.raises(ConfigError, match=error):
            export(src, dst, half=False, overrides=[override])
        assert not dst.exists()
        return
    export(src, dst, half=False, overrides=[override])
    stored = load_checkpoint(dst, expect=cfg).config
    assert cfg.model.offroad_prior != 2.5
    assert stored.model.offroad_prior == 2.5 and stored.training == cfg.training
    smoke = ROOT / "configs" / "smoke.yaml"
    assert load_config_for(stored, "small.pt", smoke).model.offroad_prior == 2.5  # a run that leaves it unset
    assert load_config_for(stored, "small.pt", smoke, ["model.offroad_prior=0"]).model.offroad_prior == 0.0


def test_an_encoder_seeds_a_new_model_from_a_checkpoint_of_an_older_format(cfg: Config, tmp_path: Path) -> None:
    old = Networks(cfg)
    path = tmp_path / "old.pt"
    save_checkpoint(path, Checkpoint(cfg, old.state_dict()))
    raw = torch.load(path, weights_only=True)
    raw["format_version"] = 1
    raw["model"] = {k: v.half() if v.is_floating_point() else v for k, v in raw["model"].items()}  # as exported
    torch.save(raw, path)
    new = Networks(cfg)
    assert load_part(path, "encoder", new.encoder) == len(new.encoder.state_dict())
    for k, v in new.encoder.state_dict().items():
        torch.testing.assert_close(v, old.encoder.state_dict()[k].half().float())
    other = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, modes=cfg.model.modes + 1))
    with pytest.raises(CheckpointError, match=r"old\.pt \(decoder\): 'traj.*' has shape"):
        load_part(path, "decoder", Networks(other).decoder)


def test_a_decoded_mode_is_smooth_and_starts_at_the_agent() -> None:
    """Any coefficients decode to a path whose step-to-step second difference is bounded by the
    basis (a Bernstein polynomial's second derivative is at most n(n-1) times its coefficients'
    largest second difference), so per-step zig-zags cannot be expressed."""
    steps, dt = 80, 0.1
    basis = TrajectoryBasis(steps, dt)
    coef = torch.rand(500, basis.outputs) * 2 - 1  # every coefficient anywhere in [-1, 1]
    anchor = constant_velocity_anchor(torch.full((500, 1), 10.0), anchor_times(steps, dt))
    out = basis(coef[:, None], anchor, torch.zeros(500, 1))
    n = basis.degree
    bound = RESIDUAL_SCALE * n * (n - 1) * 4 / steps**2
    d2 = out.mean[..., 2:, :] - 2 * out.mean[..., 1:-1, :] + out.mean[..., :-2, :]
    assert float(d2.norm(dim=-1).max()) <= bound * 2**0.5 + 1e-5  # the anchor is linear in time
    first = out.mean[:, 0, 0] - torch.tensor([10.0 * dt, 0.0])
    assert float(first.norm(dim=-1).max()) <= RESIDUAL_SCALE * 2**0.5 * n / steps + 1e-5  # b_1(1/T) <= n/T
    assert bool((out.sigma > 0).all())
