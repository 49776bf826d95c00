"""The launcher on Ray: a run and its resume on the session's cluster, SIGTERM on a Ray it starts itself."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from distributed.launch import main as launch_main
from learner.checkpoint import load_checkpoint
from tests.conftest import ROOT

pytestmark = pytest.mark.slow


def _last_json(text: str) -> dict:  # type: ignore[type-arg]
    return json.loads([line for line in text.splitlines() if line.startswith("{")][-1])


def test_launch_resume_and_refusals(
    ray_cluster: Any, smoke_args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    ray_args = ["--address", ray_cluster.address, "--no-progress"]
    base = [*smoke_args, "--set", "training.online_steps=120", "--num-actors", "2", *ray_args]
    refused = [*base, "--variant", "mcts-online", "--set", "planner.prior=q", "--out", str(out)]
    assert launch_main(refused) == 2
    assert "the variant mcts-online plans with planner.prior=uniform" in capsys.readouterr().err
    assert launch_main([*base, "--out", str(out)]) == 0
    first = _last_json(capsys.readouterr().out)
    assert first["env_steps"] >= 120 and first["version"] > 1 and first["rejected"] == 0
    service = load_checkpoint(out / "checkpoints" / "last.pt").state["service"]
    assert service["env_steps"] == first["env_steps"]

    resume = ["--resume", str(out), "--num-actors", "1", *ray_args]
    assert launch_main([*resume, "--set", "training.online_steps=240"]) == 0
    second = _last_json(capsys.readouterr().out)
    assert second["env_steps"] >= 240 and second["version"] > first["version"]
    state = load_checkpoint(out / "checkpoints" / "last.pt").state
    assert state["service"]["accepted"]["transitions"] >= service["accepted"]["transitions"]
    assert state["learner"]["replay"]["size"] == state["service"]["accepted"]["transitions"]

    assert launch_main([*resume, "--set", "model.hidden_dim=64"]) == 2
    assert "only training.*" in capsys.readouterr().err
    # one checkpoint format: the local runner continues a Ray run (its scenario order afresh)
    local = ["--resume", str(out), "--local", "--no-progress", "--set", "training.online_steps=300"]
    assert launch_main(local) == 0
    assert "written by a Ray run" in capsys.readouterr().err
    assert load_checkpoint(out / "checkpoints" / "last.pt").state["service"]["env_steps"] >= 300


def test_sigterm_checkpoints_and_exits_cleanly(smoke_args: list[str], tmp_path: Path) -> None:
    # the launcher's own Ray (no --address), as `make run` starts it
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "distributed.launch", *smoke_args, "--set", "training.online_steps=1000000"]
    proc = subprocess.Popen(
        [*cmd, "--num-actors", "1", "--num-cpus", "2", "--no-progress", "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:  # until the learner has taken in some transitions
            try:
                if json.loads((out / "status.json").read_text())["env_steps"] > 0:
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-2000:]
    assert f"stopped by signal {int(signal.SIGTERM)}" in stderr
    assert _last_json(stdout)["env_steps"] > 0
    assert load_checkpoint(out / "checkpoints" / "last.pt").state["service"]["env_steps"] > 0
