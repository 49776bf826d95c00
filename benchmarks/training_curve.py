"""Summarise a training run's curves from its TensorBoard logs.

    python benchmarks/training_curve.py runs/NAME [--bins 5]

Prints, per equal slice of the run's episodes, the mean success rate, episode reward and epsilon
(TensorBoard scalars train/success, train/reward, train/epsilon). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("run", type=Path)
    p.add_argument("--bins", type=int, default=5)
    args = p.parse_args()
    acc = EventAccumulator(str(args.run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    series = {k: acc.Scalars(f"train/{k}") for k in ("success", "reward", "epsilon")}
    n = len(series["success"])
    if n == 0:
        raise SystemExit(f"{args.run}: no train/success scalars yet")
    rows = []
    for chunk in np.array_split(np.arange(n), min(args.bins, n)):
        row = {"episodes": f"{chunk[0] + 1}-{chunk[-1] + 1}", "env_steps": int(series["success"][chunk[-1]].step)}
        for k, events in series.items():
            row[k] = float(np.mean([events[i].value for i in chunk]))
        rows.append(row)
        print(
            f"episodes {row['episodes']:>9s} (to step {row['env_steps']:6d}): success {row['success']:.2f} "
            f"reward {row['reward']:7.1f} epsilon {row['epsilon']:.2f}"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
