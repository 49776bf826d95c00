"""Summarise a training run's curves from its TensorBoard logs.

    python benchmarks/training_curve.py runs/NAME [--bins 5]

Prints, per equal slice of the run's episodes, the mean success rate, episode reward, epsilon and
hindsight GMM loss of the training episodes (TensorBoard train/*), and the learner's TD loss, mean
Q and consistency term over the same env steps (what to watch for a run that diverges), then every
greedy probe on the
fixed held-out scenarios (probes.jsonl, when training.probe_every_steps > 0; q_success / q_reward:
the run's Q acted on greedily, without search, for variants with a Q prior). Last line: one JSON
object {"train": [...], "probes": [...]}.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

LEARNER = ("q_loss", "q_mean", "consistency_loss")
"""The learner's scalars shown beside the episodes' (those a variant logs)."""


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run", type=Path)
    p.add_argument("--bins", type=int, default=5)
    args = p.parse_args()
    acc = EventAccumulator(str(args.run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = acc.Tags()["scalars"]
    series = {k: acc.Scalars(f"train/{k}") for k in ("success", "reward", "epsilon")}
    gmm = [e.value for e in acc.Scalars("train/gmm_loss")] if "train/gmm_loss" in tags else []
    learner = {k: acc.Scalars(f"train/{k}") for k in LEARNER if f"train/{k}" in tags}
    n = len(series["success"])
    if n == 0:
        raise SystemExit(f"{args.run}: no train/success scalars yet")
    rows = []
    for chunk in np.array_split(np.arange(n), min(args.bins, n)):
        row = {"episodes": f"{chunk[0] + 1}-{chunk[-1] + 1}", "env_steps": int(series["success"][chunk[-1]].step)}
        for k, events in series.items():
            row[k] = float(np.mean([events[i].value for i in chunk]))
        # one gmm_loss per belief update, i.e. per episode, in the same order
        if len(gmm) == n:
            row["gmm_loss"] = float(np.mean([gmm[i] for i in chunk]))
        # the learner's scalars are logged against env steps: the slice's steps since the last one
        start = int(series["success"][chunk[0] - 1].step) if chunk[0] else -1
        for key in LEARNER:
            values = [e.value for e in learner.get(key, []) if start < e.step <= row["env_steps"]]
            if values:
                row[key] = float(np.mean(values))
        rows.append(row)
        print(
            f"episodes {row['episodes']:>9s} (to step {row['env_steps']:6d}): success {row['success']:.2f} "
            f"reward {row['reward']:7.1f} epsilon {row['epsilon']:.2f}"
            + "".join(f" {k} {row[k]:.2f}" for k in ("gmm_loss", *LEARNER) if k in row)
        )
    probes_file = args.run / "probes.jsonl"
    probes = [json.loads(line) for line in probes_file.read_text().splitlines()] if probes_file.is_file() else []
    for pr in probes:
        extra = "".join(f" {k} {pr[k]:.2f}" for k in ("minADE", "consistency", "q_success", "q_reward") if k in pr)
        print(
            f"probe at step {pr['env_steps']:6d}: success {pr['success']:.2f} reward {pr['reward']:7.1f}"
            f" task_time {pr['task_time']:.0f}{extra}"
        )
    print(json.dumps({"train": rows, "probes": probes}))


if __name__ == "__main__":
    main()
