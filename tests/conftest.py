from __future__ import annotations

from pathlib import Path

import pytest

from common.config import Config
from common.loading import load_config

ROOT = Path(__file__).resolve().parent.parent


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
