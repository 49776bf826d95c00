"""Fault-injection soak: a Ray run whose rollout actors are killed, and whose learner is stopped and resumed.

    python benchmarks/soak.py [--config configs/default.yaml] [--minutes 6] [--actors 2] [--kill-every 40]

Runs the launcher (a private Ray, token authentication on) as a child process. Every
`--kill-every` seconds a random rollout actor's process is killed with SIGKILL (its pid comes from
the run's status.json); Ray restarts it. Half-way through, the launcher gets SIGTERM: it
checkpoints and exits; the soak resumes the run with `--resume` and goes on killing actors until
`--minutes` have passed, then stops the run with SIGTERM again.

It checks that nothing accepted is lost across the learner restart (the checkpoint's replay size
and accepted counts equal those the resumed learner restored) and that every restarted actor
acted again with the learner's latest weights (a stats message of the new incarnation carrying a
weight version at least the learner's version when it was killed). It prints deaths, restarts,
transitions sent / accepted / dropped by reason, rejected messages, replay size before and after
the restart, and the weight versions each actor was seen with. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

# run as `python benchmarks/soak.py`, this folder comes first on sys.path, and its distributed.py
# would shadow the `distributed` package
sys.path = [p for p in sys.path if Path(p).resolve() != Path(__file__).resolve().parent]

from distributed.learner_service import transitions_dropped  # noqa: E402
from learner.checkpoint import load_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def read_status(out: Path) -> dict[str, Any] | None:
    try:
        return dict(json.loads((out / "status.json").read_text()))
    except (OSError, ValueError):
        return None


def launch(args: list[str], log: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "distributed.launch", *args, "--no-progress"]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=open(log, "a"), text=True)  # noqa: SIM115


def checkpoint_counts(path: Path) -> dict[str, Any]:

    state = load_checkpoint(path).state
    service = state["service"]
    return {
        "replay": int(state["learner"]["replay"]["size"]),
        "accepted": dict(service["accepted"]),
        "dropped": dict(service["dropped"]),
        "rejected": int(sum(service["rejected"].values())),
        "staged": int(service["staged"]),
        "env_steps": int(service["env_steps"]),
        "version": int(state["learner"]["counters"]["version"]),
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "default.yaml")
    p.add_argument("--minutes", type=float, default=6.0)
    p.add_argument("--actors", type=int, default=2)
    p.add_argument("--kill-every", type=float, default=40.0)
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rnd = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="soak-"))
    out, log = work / "run", work / "launcher.log"
    common = ["--num-actors", str(args.actors), "--num-cpus", str(args.cpus)]
    first = ["--config", str(args.config), "--out", str(out), *common]
    for kv in ("training.online_steps=100000000", "training.probe_every_steps=0", "distributed.max_restarts=1000"):
        first += ["--set", kv]
    quiet = 45.0  # no kills this close to the learner restart or the end, so restarts can be observed
    t0 = time.monotonic()
    t_end, t_restart = t0 + args.minutes * 60, t0 + args.minutes * 30
    kills: list[dict[str, Any]] = []
    # phase -> actor -> incarnation -> weight versions its stats messages carried
    seen: dict[int, dict[int, dict[int, set[int]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(set)))
    sent: dict[tuple[int, int, int], int] = {}
    incarnations: list[dict[str, int]] = []
    phase, restart = 0, {}
    proc = launch(first, log)
    next_kill = t0 + args.kill_every
    while True:
        time.sleep(1.0)
        now = time.monotonic()
        if proc.poll() is not None:
            raise SystemExit(f"the launcher exited early ({proc.returncode}); see {log}")
        status = read_status(out)
        if status is not None:
            for i, a in status["actors"].items():
                inc = int(a.get("incarnation", 0))
                seen[phase][int(i)][inc].add(int(a["version"]))
                sent[(phase, int(i), inc)] = int(a.get("transitions_sent", 0))
        calm = min(abs(now - t_restart), t_end - now) < quiet
        if status is not None and now >= next_kill and not calm:
            alive = {int(i): a for i, a in status["actors"].items() if "pid" in a}
            if alive:
                i = rnd.choice(sorted(alive))
                try:
                    os.kill(int(alive[i]["pid"]), signal.SIGKILL)
                    kills.append(
                        {
                            "phase": phase,
                            "actor": i,
                            "incarnation": int(alive[i]["incarnation"]),
                            "learner_version": int(status["version"]),
                        }
                    )
                except ProcessLookupError:
                    pass
            next_kill = now + args.kill_every
        if phase == 0 and now >= t_restart:
            incarnations.append(dict(status["incarnations"]) if status else {})
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=300)
            saved = checkpoint_counts(out / "checkpoints" / "last.pt")
            (out / "status.json").unlink(missing_ok=True)
            proc = launch(["--resume", str(out), *common], log)
            restored = None
            while restored is None and proc.poll() is None:
                time.sleep(1.0)
                for line in log.read_text().splitlines()[::-1]:
                    if line.startswith("resumed "):
                        restored = json.loads(line[len("resumed ") :])
                        break
            if restored is None:
                raise SystemExit(f"the resumed launcher exited ({proc.returncode}); see {log}")
            restart = {"saved": saved, "restored": restored}
            phase = 1
            next_kill = time.monotonic() + args.kill_every
        if now >= t_end:
            incarnations.append(dict(status["incarnations"]) if status else {})
            break
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=300)
    final = checkpoint_counts(out / "checkpoints" / "last.pt")

    saved, restored = restart["saved"], restart["restored"]
    lost = saved["accepted"]["transitions"] - restored["accepted"]["transitions"]
    # each killed incarnation's successor was seen acting with weights at least as new as the
    # learner's when the kill happened
    resynced = [
        max(seen[k["phase"]][k["actor"]].get(k["incarnation"] + 1, {-1})) >= k["learner_version"] for k in kills
    ]
    versions = {
        f"phase{ph}/actor{i}": {inc: [min(v), max(v)] for inc, v in sorted(incs.items())}
        for ph, actors in seen.items()
        for i, incs in sorted(actors.items())
    }
    print(f"actor kills: {len(kills)} (SIGKILL every {args.kill_every:.0f} s); incarnations per phase: {incarnations}")
    print(
        f"learner restart (SIGTERM, --resume): replay {saved['replay']} saved -> {restored['replay']} restored; "
        f"accepted transitions {saved['accepted']['transitions']} -> {restored['accepted']['transitions']} "
        f"(lost {lost})"
    )
    dropped_t = transitions_dropped(final["dropped"])
    # the final checkpoint's staged transitions: episodes in progress when the run was stopped
    accounted = final["env_steps"] == final["accepted"]["transitions"] + dropped_t + final["staged"]
    print(
        f"transitions: sent {sum(sent.values())} (as the actors' stats reported them, up to each "
        f"incarnation's last finished episode), received {final['env_steps']} = accepted "
        f"{final['accepted']['transitions']} (replay {final['replay']}) + dropped {dropped_t} "
        f"{final['dropped']} + {final['staged']} staged at the final stop: "
        f"{'all accounted for' if accounted else 'NOT ACCOUNTED'}; rejected messages "
        f"{final['rejected']}"
    )
    print(f"weight versions seen [min, max] per incarnation: {versions}")
    print(f"restarted actors that acted again with the latest weights: {sum(resynced)}/{len(resynced)}")
    print(
        json.dumps(
            {
                "minutes": args.minutes,
                "actor_kills": len(kills),
                "learner_restarts": 1,
                "transitions_sent_reported": sum(sent.values()),
                "transitions_received": final["env_steps"],
                "transitions_accepted": final["accepted"]["transitions"],
                "dropped": final["dropped"],
                "all_received_accounted": accounted,
                "rejected": final["rejected"],
                "replay_before_restart": saved["replay"],
                "replay_after_restart": restored["replay"],
                "accepted_lost": lost,
                "restarted_actors_resynced": sum(resynced),
                "restarted_actors": len(resynced),
                "final_version": final["version"],
            }
        )
    )


if __name__ == "__main__":
    main()
