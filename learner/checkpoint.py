"""The checkpoint format every part of the project reads and writes.

One file: format version, the full config, the networks' state_dict, optional optimizer /
scheduler / replay / counter state, and metadata (git commit, time, steps). Saved atomically;
loaded with `torch.load(weights_only=True)`, so a file can carry tensors and plain containers but
never code. Loading against a config checks the format version and every tensor shape and says
which one differs.
"""

from __future__ import annotations

import io
import pickle
import subprocess
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from common.config import Config, ConfigError
from common.files import write_atomically
from common.loading import SIZED, config_from_dict, load_config, load_config_for

if TYPE_CHECKING:
    from learner.models.networks import Networks

FORMAT_VERSION = 2
OLD_FORMATS = {
    1: "its f_rho is the residual b = z + W GRUCell(z, b) and its decoders regress independent "
    "per-step offsets; this code's f_rho is a gated recurrent state and its decoders are smooth"
}
"""What changed in the networks since each older format, for the message that refuses one."""

MEANT_BEFORE = {
    ("training", "init"): None,
    ("model", "offroad_prior"): 0.0,
    ("model", "frame_gate"): False,
    ("model", "lane_refinement"): 0,
}
"""Config keys added within this format version, with what a stored config that predates each one
meant: such a checkpoint is read with that value, not with whatever the key's default is today
(checkpoints from before `model.lane_refinement` decode without it, whatever the default)."""

REMOVED = {
    ("model", "anchor"): "constant_velocity",
    ("training", "offline_offroad_weight"): 0.0,
    ("training", "offline_offroad_score_weight"): 0.0,
    ("distributed", "weight_sync"): "step",
}
"""Config keys a later release removed, with the one value the code still implements. A stored
config is read without them; one whose networks meant another value (a `model.*` key: modes on
another anchor) is refused by name, while a training or distributed key changes no weights."""


class CheckpointError(RuntimeError):
    """A checkpoint is unreadable, of another format version, or does not fit the config."""


PROJECT = Path(__file__).resolve().parent.parent


def run_config(
    config: str | Path | None,
    overrides: list[str] | tuple[str, ...] = (),
    model: Path | bytes | None = None,
    free: tuple[str, ...] = (),
) -> Config:
    """A run's config, the one way every command makes it: the defaults, then the stored model and
    observation keys of `model` (the checkpoint a run starts from, or an evaluation runs), then the
    YAML file, then `--set`. A model or observation key the file or `--set` sets to another value
    than `model` was trained with is an error naming the key and both values (keys in `free` and
    those no network learns aside)."""
    if model is None:
        return load_config(config, overrides)
    return load_config_for(load_checkpoint(model).config, str(source_name(model)), config, overrides, free)


def start_model(name: str | None) -> Path | None:
    """The checkpoint `training.init` names (relative to the working directory, or else to the
    project root); None for a run from random weights."""
    if name is None:
        return None
    path = Path(name)
    if not path.is_absolute() and not path.is_file():
        path = PROJECT / path
    if not path.is_file():
        raise CheckpointError(f"training.init: {name}: no such checkpoint (set training.init=null for random weights)")
    return path.resolve()


def start_name(path: Path) -> str:
    """How a run's config names its start model: relative to the project root where it lies inside
    it (a checkpoint names no folder of this machine), else absolute; a resume from any working
    directory finds it again."""
    path = path.resolve()
    return str(path.relative_to(PROJECT)) if path.is_relative_to(PROJECT) else str(path)


@dataclass
class Checkpoint:
    config: Config
    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None = None
    state: dict[str, Any] = field(default_factory=dict)
    """Anything else a trainer needs to resume: scheduler, counters, replay, RNG states."""
    metadata: dict[str, Any] = field(default_factory=dict)


def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def save_checkpoint(path: Path, ckpt: Checkpoint, steps: int = 0) -> None:
    payload = {
        "format_version": FORMAT_VERSION,
        "config": ckpt.config.to_dict(),
        "model": ckpt.model,
        "optimizer": ckpt.optimizer,
        "state": ckpt.state,
        "metadata": {"git_commit": git_commit(), "time": time.time(), "steps": steps, **ckpt.metadata},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, lambda tmp: torch.save(payload, tmp))


def source_name(source: Path | bytes) -> Path | str:
    """What messages call a checkpoint: its path, or that it came as bytes."""
    return "<checkpoint bytes>" if isinstance(source, bytes) else source


def load_checkpoint(source: Path | bytes, expect: Config | None = None) -> Checkpoint:
    """Read a checkpoint (a file, or its bytes); with `expect`, check that its networks have the
    shapes `expect` builds."""
    path = source_name(source)
    if not isinstance(source, bytes) and not Path(source).is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        raw = torch.load(
            io.BytesIO(source) if isinstance(source, bytes) else source, map_location="cpu", weights_only=True
        )
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"{path}: refused to load (it holds more than tensors and plain data): {exc}") from exc
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: unreadable or corrupt checkpoint ({exc})") from exc
    if not isinstance(raw, dict) or "format_version" not in raw:
        raise CheckpointError(f"{path}: not a checkpoint of this project")
    if raw["format_version"] != FORMAT_VERSION:
        why = OLD_FORMATS.get(raw["format_version"])
        raise CheckpointError(
            f"{path}: checkpoint format version {raw['format_version']}, this code reads version {FORMAT_VERSION}"
            + (f" ({why}); retrain it, e.g. python -m distributed.offline" if why else "")
        )
    try:
        cfg = config_from_dict(stored_config(raw["config"], path), f"{path} (stored config)")
    except ConfigError as exc:
        raise CheckpointError(str(exc)) from exc
    ckpt = Checkpoint(cfg, raw["model"], raw.get("optimizer"), raw.get("state") or {}, raw.get("metadata") or {})
    if expect is not None:
        from learner.models.networks import Networks

        check_shapes(path, ckpt.model, Networks(expect))
    return ckpt


def load_networks(source: Path | bytes, cfg: Config) -> Networks:
    """The networks `cfg` builds, holding a checkpoint's weights: how a run, an evaluation or a probe
    turns a checkpoint into networks (`check_shapes` first)."""
    from learner.models.networks import Networks

    net, ckpt = Networks(cfg), load_checkpoint(source)
    check_shapes(source_name(source), ckpt.model, net)
    net.load_state_dict(ckpt.model)
    return net


def stored_config(data: Any, name: object = "a checkpoint") -> Any:
    """A checkpoint's stored config dict with every key of `MEANT_BEFORE` it lacks filled in and
    every key of `REMOVED` taken out (a ConfigError where a removed model key holds a value that is
    gone)."""
    if not isinstance(data, dict):
        return data  # config_from_dict's error to report
    out = {sec: dict(v) if isinstance(v, dict) else v for sec, v in data.items()}
    for (sec, key), kept in REMOVED.items():
        section = out.get(sec)
        if isinstance(section, dict) and key in section and section.pop(key) != kept and sec in SIZED:
            raise ConfigError(
                f"{name}: its stored config has {sec}.{key}={data[sec][key]!r}, an option this release removed (only "
                f"{kept!r} remains); use the release that trained it, or retrain"
            )
    for (sec, key), value in MEANT_BEFORE.items():
        if isinstance(out.setdefault(sec, {}), dict):
            out[sec].setdefault(key, value)
    return out


def load_part(source: Path, prefix: str, into: nn.Module) -> int:
    """Seed one sub-network (e.g. `encoder`) from a checkpoint of this project of any format version
    whose sub-network has the same shapes: format 1 changed f_rho and the decoders, not f_theta.
    Returns the number of tensors loaded."""
    try:
        raw = torch.load(source, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{source}: unreadable or corrupt checkpoint ({exc})") from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("model"), dict):
        raise CheckpointError(f"{source}: not a checkpoint of this project")
    part = {k[len(prefix) + 1 :]: v.float() for k, v in raw["model"].items() if k.startswith(prefix + ".")}
    check_shapes(f"{source} ({prefix})", part, into)
    into.load_state_dict(part)
    return len(part)


def check_shapes(path: Path | str, state: dict[str, torch.Tensor], net: nn.Module) -> None:
    want = net.state_dict()
    missing = sorted(set(want) - set(state))
    extra = sorted(set(state) - set(want))
    if missing or extra:
        raise CheckpointError(f"{path}: networks differ from the config: missing {missing[:3]}, unexpected {extra[:3]}")
    for k, v in want.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"{path}: '{k}' has shape {tuple(state[k].shape)} in the checkpoint but {tuple(v.shape)} "
                "under this config (check model.* and observation.* sizes)"
            )
