"""The experiment runner and the results it turns into tables, findings and figures."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import pytest
import yaml

from common.config import ConfigError
from distributed import experiments, specs
from distributed.experiments import plan
from distributed.series import last_written, series_folder
from distributed.specs import Spec, load_spec

ROOT = Path(__file__).resolve().parent.parent
SPECS = sorted((ROOT / "configs" / "experiments").glob("table*.yaml"))
REACTIVE_SPECS = sorted((ROOT / "configs" / "experiments" / "reactive").glob("table*.yaml"))
"""The first run's specs, in reactive traffic: their committed reports rebuild Part 2 of docs/RESULTS.md."""


def write_spec(tmp_path: Path, data: dict[str, Any]) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def runner_args(**kw: Any) -> argparse.Namespace:
    return argparse.Namespace(**{"num_actors": 2, "num_cpus": 2, "address": None, **kw})


def fake_finished_run(run: Path, steps: int, schedule: int | None = None) -> None:
    """A run's checkpoint and status after `steps` env steps of a `schedule`-step run (`steps` if None)."""
    (run / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"")
    (run / "status.json").write_text(json.dumps({"env_steps": steps, "online_steps": schedule or steps}))


def test_plan_trains_each_policy_once_resumes_partial_runs_and_shares_evaluations(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shipped = tmp_path / "checkpoints"  # the baselines' offline models, present (a plan only names them)
    shipped.mkdir()
    for name in ("default", "mtr", "gameformer"):
        (shipped / f"offline_{name}.pt").write_bytes(b"")
    monkeypatch.setattr(experiments, "offline_checkpoint", lambda p=None: shipped / f"offline_{p or 'default'}.pt")
    tables = [load_spec(p) for p in SPECS]
    out = tmp_path / "runs"
    target = specs.spec_config(tables[0]).training.online_steps
    fake_finished_run(specs.train_dir(out, "dqn", 0), target)  # done: skipped
    # stopped half way to the 100,000 steps of Table I's series: resumed
    fake_finished_run(specs.train_dir(out, "mcts-online", 0), 50000, schedule=100000)
    todo = plan(tables, out, runner_args())
    trains = [cmd for what, cmd, _ in todo if what.startswith("train")]
    # ten learning rows (two on the MTR / GameFormer models, two on the scaled reward) and the Fig. 4
    # control, three seeds, one finished
    assert len(trains) == (10 + 1) * 3 - 1
    resumed = [cmd for cmd in trains if "--resume" in cmd]
    assert len(resumed) == 1 and resumed[0][resumed[0].index("--resume") + 1].endswith("mcts-online-s0")
    # Table I's series rows start on its series' 100,000 steps (the stopped one resumes on its own)
    long = [cmd for cmd in trains if "training.online_steps=100000" in cmd]
    names = {Path(cmd[cmd.index("--out") + 1]).name for cmd in long}
    long_runs = {f"{p}-s{k}" for p in ("mcts-dqn-online-ego", "mcts-dqn-offline", "mcts-online") for k in range(3)}
    assert names == long_runs - {"mcts-online-s0"}
    evals = [target for what, _, target in todo if what.startswith("evaluate")]
    assert len(evals) == len(set(evals))
    # Table I: 4 fixed rows once + 10 learning rows x 3 seeds; Tables II and III add their
    # non-default rows x 3 seeds (their default rows are Table I's full method)
    assert len(evals) == 4 + 10 * 3 + 4 * 3 + 2 * 3
    first_six = [t.name for t in evals[:9]]
    assert all(name.endswith("-s0") for name in first_six)  # seed 0 of every row comes first
    # Table I's series: three learning rows x 3 seeds, after every evaluation
    series = [i for i, (what, _, _) in enumerate(todo) if what.startswith("series")]
    assert len(series) == 3 * 3 and min(series) > max(i for i, (w, _, _) in enumerate(todo) if w.startswith("evaluate"))


def test_a_series_row_is_evaluated_after_its_training_and_its_control_until_up_to_date(tmp_path: Path) -> None:
    spec_path = write_spec(
        tmp_path,
        {
            "seeds": [3],
            "rows": [{"row": "IDM", "policy": "idm"}, {"row": "DQN", "policy": "dqn"}],
            "series": {"rows": ["DQN"], "control": "IDM"},
        },
    )
    spec, out = load_spec(spec_path), tmp_path / "runs"
    run = specs.train_dir(out, "dqn", 3)
    fake_finished_run(run, specs.spec_config(spec).training.online_steps)
    todo = plan([spec], out, runner_args())
    assert [what for what, _, _ in todo] == [
        "evaluate spec 'IDM' seed 3",
        "evaluate spec 'DQN' seed 3",
        "series spec 'DQN' seed 3",
    ]
    cmd = todo[-1][1]
    assert cmd[cmd.index("distributed.series") + 1] == str(run) and cmd[cmd.index("--policy") + 1] == "dqn"
    assert cmd[cmd.index("--control") + 1] == str(specs.eval_dir(out, spec.rows[0], 3) / "report.json")
    evaluation = specs.spec_config(spec).evaluation
    folder = series_folder(run, "dqn", evaluation.suite, evaluation.episodes)
    folder.mkdir(parents=True)
    (folder / "series.json").write_text(json.dumps({"last_written": last_written(run)}))
    assert [what for what, _, _ in plan([spec], out, runner_args())][-1] != "series spec 'DQN' seed 3"
    (run / "checkpoints" / "last.pt").write_bytes(b"trained further")  # a new last checkpoint
    os.utime(run / "checkpoints" / "last.pt", ns=(1, 1))
    assert [what for what, _, _ in plan([spec], out, runner_args())][-1] == "series spec 'DQN' seed 3"


def test_a_series_schedule_starts_its_runs_longer_without_probes_and_never_lengthens_a_started_one(
    tmp_path: Path,
) -> None:
    rows = [{"row": "IDM", "policy": "idm"}, {"row": "DQN", "policy": "dqn"}, {"row": "B", "policy": "mcts-online"}]
    series = {"rows": ["DQN"], "control": "IDM", "steps": 70000}
    long = load_spec(write_spec(tmp_path, {"seeds": [0], "rows": rows, "series": series}))
    (tmp_path / "other").mkdir()
    other = load_spec(write_spec(tmp_path / "other", {"seeds": [0], "rows": [{"row": "DQN again", "policy": "dqn"}]}))
    out, run = tmp_path / "runs", specs.train_dir(tmp_path / "runs", "dqn", 0)
    base = specs.spec_config(long).training.online_steps
    assert base < 70000

    def trains(tables: list[Spec]) -> dict[str, list[str]]:
        return {target.name: cmd for what, cmd, target in plan(tables, out, runner_args()) if what.startswith("train")}

    for tables in ([long, other], [other, long]):  # whichever table names the run first
        fresh = trains(tables)
        assert set(fresh) == {"dqn-s0", "mcts-online-s0"}
        assert "training.online_steps=70000" in fresh["dqn-s0"] and "training.probe_every_steps=0" in fresh["dqn-s0"]
        assert not any("online_steps" in a or "probe_every" in a for a in fresh["mcts-online-s0"])
    fake_finished_run(run, 40000, schedule=70000)  # stopped on the way: resumed on its own schedule
    resumed = trains([long, other])["dqn-s0"]
    assert "--resume" in resumed and not any("online_steps" in a or "probe_every" in a for a in resumed)
    fake_finished_run(run, base)  # trained on the config's schedule, by a table without the series
    assert not trains([other])
    with pytest.raises(ConfigError, match=f"trains for {base:,} env steps and the plan needs 70,000"):
        plan([long, other], out, runner_args())
    fake_finished_run(run, 70000)
    assert list(trains([long, other])) == ["mcts-online-s0"]


def test_an_evaluation_is_redone_when_its_run_trains_further_or_is_trained_by_the_same_plan(tmp_path: Path) -> None:
    spec = load_spec(
        write_spec(
            tmp_path, {"seeds": [0], "rows": [{"row": "IDM", "policy": "idm"}, {"row": "B", "policy": "mcts-online"}]}
        )
    )
    out, target = tmp_path / "runs", specs.spec_config(spec).training.online_steps
    run = specs.train_dir(out, "mcts-online", 0)
    for row in spec.rows:
        report = specs.eval_dir(out, row, 0) / "report.json"
        report.parent.mkdir(parents=True)
        report.write_text("{}")
    fake_finished_run(run, target // 2, schedule=target)  # still training: its evaluation is redone after
    assert [w for w, _, _ in plan([spec], out, runner_args())] == [
        "train mcts-online seed 0",
        "evaluate spec 'B' seed 0",
    ]
    fake_finished_run(run, target)
    report = specs.eval_dir(out, spec.rows[1], 0) / "report.json"
    os.utime(report, ns=(5, 5))
    os.utime(run / "checkpoints" / "last.pt", ns=(1, 1))  # the report is newer than the weights: done
    assert plan([spec], out, runner_args()) == []
    os.utime(run / "checkpoints" / "last.pt", ns=(9, 9))  # trained further since the report
    assert [w for w, _, _ in plan([spec], out, runner_args())] == ["evaluate spec 'B' seed 0"]


def test_a_trained_dqn_prior_is_evaluated_at_the_tau_tuned_for_its_run_until_it_trains_further(tmp_path: Path) -> None:
    rows = [{"row": "DQN prior", "policy": "mcts-dqn-offline"}, {"row": "belief", "policy": "mcts-online"}]
    spec = load_spec(write_spec(tmp_path, {"rows": rows, "seeds": [3]}))
    out = tmp_path / "runs"
    target = specs.spec_config(spec).training.online_steps
    run = specs.train_dir(out, "mcts-dqn-offline", 3)
    for name in ("mcts-dqn-offline", "mcts-online"):
        fake_finished_run(specs.train_dir(out, name, 3), target)
    todo = plan([spec], out, runner_args())
    # the uniform prior has no tau: only the DQN prior's run is tuned, before either evaluation
    assert [what for what, _, _ in todo] == [
        "tune mcts-dqn-offline seed 3",
        "evaluate spec 'DQN prior' seed 3",
        "evaluate spec 'belief' seed 3",
    ]
    tune, evaluate = todo[0][1], todo[1][1]
    assert tune[tune.index("distributed.tune_prior") + 1 :][:4] == [
        "--checkpoint", str(run / "checkpoints" / "last.pt"), "--out", str(run / "checkpoints" / "tuned.pt"),
    ]  # fmt: skip
    assert tune[tune.index("--config") + 1] == str(spec.config)  # held out after the runs' own scenarios
    assert evaluate[evaluate.index("--checkpoint") + 1] == str(run / "checkpoints" / "tuned.pt")
    belief = todo[2][1]
    assert belief[belief.index("--checkpoint") + 1].endswith("mcts-online-s3/checkpoints/last.pt")
    (run / "checkpoints" / "tuned.pt").write_bytes(b"tuned")
    assert not any(what.startswith("tune") for what, _, _ in plan([spec], out, runner_args()))
    os.utime(run / "checkpoints" / "tuned.pt", ns=(1, 1))  # older than the run's last checkpoint
    assert [what for what, _, _ in plan([spec], out, runner_args())][0] == "tune mcts-dqn-offline seed 3"


def test_belief_rows_are_evaluated_beside_their_offline_model_on_the_same_steps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("default", "mtr", "gameformer"):
        (tmp_path / f"offline_{name}.pt").write_bytes(b"")
    shipped = tmp_path / "offline_default.pt"
    monkeypatch.setattr(experiments, "offline_checkpoint", lambda p=None: tmp_path / f"offline_{p or 'default'}.pt")
    todo = plan([load_spec(p) for p in SPECS], tmp_path / "runs", runner_args())
    compared = {t.name for what, cmd, t in todo if "--compare-offline" in cmd}
    # Table I's five rows whose belief learns online, three seeds; Tables II and III's planner
    # settings are not re-measured against it
    belief = (
        "mcts-online",
        "mcts-il-online",
        "mcts-dqn-online",
        "mcts-dqn-online-ego",
        "mcts-dqn-online-ego_reward-scale-0.25",
    )
    assert compared == {f"{run}-s{seed}" for run in belief for seed in (0, 1, 2)}
    for _, cmd, _ in todo:
        if "--compare-offline" in cmd:
            assert cmd[cmd.index("--compare-offline") + 1] == str(shipped)


CHILD = """
import signal, sys, time
signal.signal(signal.SIGTERM, lambda *a: sys.exit(7))  # a launcher checkpoints, then exits
print("ready", flush=True)
time.sleep(60)
"""
RUNNER = """
import sys
from pathlib import Path
from distributed.recorded import run_recorded
out = Path(sys.argv[1])
print(*run_recorded([sys.executable, "-c", sys.argv[2]], out / "child.log", out, "train x seed 0"), flush=True)
"""


def test_a_signal_to_the_runner_stops_its_command_cleanly_and_records_its_time(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    runner = subprocess.Popen(
        [sys.executable, "-c", RUNNER, str(tmp_path), CHILD], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    log = tmp_path / "child.log"
    deadline = time.time() + 60
    while not (log.is_file() and "ready" in log.read_text()):
        assert time.time() < deadline and runner.poll() is None, "the command never started"
        time.sleep(0.1)
    runner.terminate()
    stdout, _ = runner.communicate(timeout=30)
    assert stdout.split() == ["7", "True"]  # the command's own exit code, and stopped by a signal
    (line,) = (tmp_path / "durations.jsonl").read_text().splitlines()
    assert json.loads(line) | {"started": 0, "seconds": 0} == {
        "what": "train x seed 0",
        "started": 0,
        "seconds": 0,
        "rc": 7,
        "stopped": True,
    }


def test_plan_skips_finished_evaluations(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path, {"rows": [{"row": "IDM", "policy": "idm"}], "seeds": [0, 1]}))
    out = tmp_path / "runs"
    (todo,) = plan([spec], out, runner_args())  # a fixed policy plays once, whatever the seeds
    assert "--policy" in todo[1] and todo[2] == specs.eval_dir(out, spec.rows[0], 0)
    (todo[2]).mkdir(parents=True)
    (todo[2] / "report.json").write_text("{}")
    assert plan([spec], out, runner_args()) == []


def test_a_predictor_row_learns_on_its_own_offline_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shipped = tmp_path / "checkpoints"
    shipped.mkdir()
    monkeypatch.setattr(experiments, "offline_checkpoint", lambda p=None: shipped / f"offline_{p or 'default'}.pt")
    rows = [
        {"row": "MTR", "policy": "mcts-dqn-offline", "predictor": "mtr"},
        {"row": "ours", "policy": "mcts-dqn-offline"},
        {"row": "MTR, no Q", "policy": "mcts-offline", "predictor": "mtr"},
    ]
    spec = load_spec(write_spec(tmp_path, {"rows": rows, "seeds": [0]}))
    out = tmp_path / "runs"
    with pytest.raises(ConfigError, match="offline_mtr.pt not found: train it with .*model.predictor=mtr"):
        plan([spec], out, runner_args())
    (shipped / "offline_mtr.pt").write_bytes(b"")
    todo = plan([spec], out, runner_args())
    trains = {target.name: cmd for what, cmd, target in todo if what.startswith("train")}
    assert set(trains) == {"mcts-dqn-offline-mtr-s0", "mcts-dqn-offline-s0"}  # the fixed MTR row trains nothing
    mtr, ours = trains["mcts-dqn-offline-mtr-s0"], trains["mcts-dqn-offline-s0"]
    assert "model.predictor=mtr" in mtr and mtr[mtr.index("--init") + 1] == str(shipped / "offline_mtr.pt")
    assert "--init" not in ours and "model.predictor=mtr" not in ours
    evals = {target.name: cmd for what, cmd, target in todo if what.startswith("evaluate")}
    assert set(evals) == {"mcts-dqn-offline-mtr-s0", "mcts-dqn-offline-s0", "mcts-offline-mtr-s0"}
    learned, fixed = evals["mcts-dqn-offline-mtr-s0"], evals["mcts-offline-mtr-s0"]
    assert learned[learned.index("--predictor") + 1] == "mtr"
    assert learned[learned.index("--checkpoint") + 1].endswith("train/mcts-dqn-offline-mtr-s0/checkpoints/tuned.pt")
    assert fixed[fixed.index("--checkpoint") + 1] == str(shipped / "offline_mtr.pt")
    assert specs.trained_policies(spec) == ["mcts-dqn-offline"]  # Fig. 4 compares our predictor's rows


def test_a_train_set_row_is_a_training_run_of_its_own(tmp_path: Path) -> None:
    rows = [
        {"row": "ours", "policy": "mcts-dqn-offline", "set": ["planner.p_threshold=0.0"]},
        {"row": "scaled", "policy": "mcts-dqn-offline", "train_set": ["training.reward_scale=0.25"]},
    ]
    spec = load_spec(write_spec(tmp_path, {"rows": rows, "seeds": [0]}))
    out = tmp_path / "runs"
    todo = plan([spec], out, runner_args())
    trains = {target.name: cmd for what, cmd, target in todo if what.startswith("train")}
    assert set(trains) == {"mcts-dqn-offline-s0", "mcts-dqn-offline_reward-scale-0.25-s0"}
    assert "training.reward_scale=0.25" in trains["mcts-dqn-offline_reward-scale-0.25-s0"]
    assert "training.reward_scale=0.25" not in trains["mcts-dqn-offline-s0"]
    evals = {target.name: cmd for what, cmd, target in todo if what.startswith("evaluate")}
    scaled = evals["mcts-dqn-offline_reward-scale-0.25-s0"]
    # evaluated on its own checkpoint (at its own tuned tau), with the config's (unscaled) reward
    assert scaled[scaled.index("--checkpoint") + 1].endswith(
        "train/mcts-dqn-offline_reward-scale-0.25-s0/checkpoints/tuned.pt"
    )
    assert "training.reward_scale=0.25" not in scaled
    assert specs.trained_policies(spec) == ["mcts-dqn-offline"]


@pytest.mark.parametrize(
    "recorded, restored, expected",
    [
        ([0, 3046], 6200, 6200),  # the 6000 probe was still running at the stop: probe at once
        ([0, 3046, 6045], 7600, 9000),  # nothing lost: the next multiple
        ([0, 3046, 10310], 11000, 12000),  # the 9000 probe started late, at 10310: it stands for 9000
        ([], 1800, 1800),  # even the first probe was lost
        (None, 1200, 1200),  # no probes file at all
    ],
)
def test_a_resumed_run_reprobes_at_once_when_its_last_due_probe_was_lost(
    tmp_path: Path, recorded: list[int] | None, restored: int, expected: int
) -> None:
    from distributed.probe import resume_probe_step

    if recorded is not None:
        (tmp_path / "probes.jsonl").write_text("".join(json.dumps({"env_steps": s}) + "\n" for s in recorded))
    assert resume_probe_step(tmp_path, restored, 3000) == expected


def test_the_probe_schedule_probes_at_zero_then_at_each_multiple(tmp_path: Path) -> None:
    from distributed.driver import ProbeSchedule

    schedule, probed = ProbeSchedule(tmp_path, 3000, 0), []
    for steps in (0, 150, 2990, 3046, 3100, 5999, 6200, 9000):
        if schedule.due(steps):
            schedule.started(steps)
            probed.append(steps)
    assert probed == [0, 3046, 6200, 9000]
    assert not ProbeSchedule(tmp_path, 0, 0).due(0)  # probes off
    resumed = ProbeSchedule(tmp_path, 3000, 7600)  # no probes.jsonl: the 6000 probe was lost
    assert resumed.due(7600)


def test_a_runs_counters_are_read_from_either_runners_checkpoint() -> None:
    from distributed.driver import Progress

    counters = {"episodes": 3, "recent_success": [1.0, 0.0, 1.0], "recent_reward": [5.0, 1.0, 4.0]}
    for state in ({"driver": counters}, {"runner": {"rng": {}, "progress": counters}}):  # now / earlier local runs
        p = Progress.from_checkpoint(state)
        assert p.state() == counters and p.postfix() == {"episodes": 3, "success": "0.67", "reward": "3.3"}
    assert Progress.from_checkpoint({}).state() == Progress().state()
