"""Commands run one at a time with their wall time recorded: what `make results` costs, across
sessions, and a signal that stops the runner stops its command cleanly."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
"""The project root: where commands run, and what relative spec paths are read from."""


def record_duration(out: Path, what: str, start: float, rc: int, stopped: bool = False) -> None:
    """One line per command run (across sessions, a stopped run's resumptions included) in
    OUT/durations.jsonl: what `make results` costs, summed by `total_hours`; `stopped`: by a signal
    (a launcher then exits 0 after its checkpoint, so the exit code does not say so)."""
    line = {"what": what, "started": start, "seconds": round(time.time() - start, 1), "rc": rc, "stopped": stopped}
    with open(out / "durations.jsonl", "a") as f:
        f.write(json.dumps(line) + "\n")


def run_recorded(cmd: list[str], log: Path, out: Path, what: str) -> tuple[int, bool]:
    """Run one command (output appended to `log`) and record its wall time. SIGTERM or SIGINT to
    this process is passed on to the command, which checkpoints and stops, and its time is still
    recorded: one signal stops the whole runner cleanly. Returns (exit code, stopped by a signal)."""
    stopped: list[int] = []
    start = time.time()
    with open(log, "a") as f:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)

        def forward(signum: int, _frame: object) -> None:
            stopped.append(signum)
            proc.send_signal(signal.SIGTERM)

        previous = {s: signal.signal(s, forward) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            rc = proc.wait()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    record_duration(out, what, start, rc, bool(stopped))
    return rc, bool(stopped)


def total_hours(out: Path) -> float:
    """Wall-clock hours of every command recorded in OUT/durations.jsonl."""
    path = out / "durations.jsonl"
    lines = path.read_text().splitlines() if path.is_file() else []
    return sum(json.loads(line)["seconds"] for line in lines) / 3600
