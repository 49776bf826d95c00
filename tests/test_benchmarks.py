"""Every benchmark runs once on a tiny setting and ends with its JSON line, as its docstring says
(`python benchmarks/NAME.py`). Their figures are measured on demand, never asserted in tests. The two
that start Ray clusters for many seconds (distributed, soak) only parse their arguments here; the
runs they time are the ones tests/test_ray.py exercises. The distributed benchmark's learner-only
part needs no Ray, and runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

SMOKE = str(ROOT / "configs" / "smoke.yaml")
SCRIPTS = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))
TINY: dict[str, list[str]] = {
    "codec.py": ["--chunk", "10", "--repeats", "2"],
    "distributed.py": ["--config", SMOKE, "--learner-only"],
    "env_step.py": ["--config", SMOKE, "--steps", "3"],
    "model.py": ["--config", SMOKE, "--decisions", "3"],
    "planner.py": ["--scenes", "1", "--repeats", "1", "--reference-scenes", "1"],
    "suites.py": ["--config", SMOKE, "--candidates", "3", "--suites", "test"],
    "headroom.py": [
        "--config",
        SMOKE,
        "--episodes",
        "1",
        "--iterations",
        "2",
        "--traffic",
        "replay",
        "--predictors",
        "idm",
        "cv",
        "--num-actors",
        "0",
        "--out",
        "headroom.json",
        "--doc",
        "RESULTS.md",
    ],  # fmt: skip
}
HELP_ONLY = {"distributed.py", "soak.py", "training_curve.py"}


def run(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    # in a scratch folder: caches and outputs land there, not in the checkout
    cmd = [sys.executable, str(ROOT / "benchmarks" / script), *args]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)


def test_every_benchmark_is_covered() -> None:
    assert set(SCRIPTS) == set(TINY) | HELP_ONLY


@pytest.mark.parametrize("script", sorted(TINY))
def test_benchmark_runs_on_a_tiny_setting(script: str, tmp_path: Path) -> None:
    if script == "headroom.py":
        (tmp_path / "RESULTS.md").write_text("<!-- headroom -->\n<!-- /headroom -->\n")
    out = run(script, TINY[script], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    json.loads(out.stdout.strip().splitlines()[-1])  # the last line is one JSON document
    if script == "headroom.py":
        assert "MCTS + constant velocity | 2 | " in (tmp_path / "RESULTS.md").read_text()
        assert len(json.loads((tmp_path / "headroom.json").read_text())["rows"]) == 2
        again = run(script, TINY[script], tmp_path)  # resumes: nothing left to measure
        assert again.returncode == 0 and again.stdout.strip().count("\n") == 0


def test_training_curve_reads_a_run(tmp_path: Path) -> None:
    cache = f"scenario.cache_dir={tmp_path / 'cache'}"
    launch = [sys.executable, "-m", "distributed.launch", "--config", SMOKE, "--set", cache, "--local"]
    subprocess.run([*launch, "--out", str(tmp_path / "r"), "--episodes", "2", "--no-progress"], cwd=ROOT, check=True)
    out = run("training_curve.py", [str(tmp_path / "r"), "--bins", "2"], tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("script", sorted(HELP_ONLY))
def test_benchmark_starts(script: str, tmp_path: Path) -> None:
    out = run(script, ["--help"], tmp_path)
    assert out.returncode == 0, out.stderr[-1500:]
    assert "usage" in out.stdout
