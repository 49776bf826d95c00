"""Suite sizes after the static-scenario filter: how many of the first K candidates the expert admits.

    python benchmarks/suites.py [--config configs/default.yaml] [--candidates 100]

Per suite and template: candidates, admitted, and why the rest failed. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

from tqdm import tqdm

from actors.expert import ExpertCache
from actors.scenarios import load_suite
from common.loading import load_config


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=Path("configs/default.yaml"))
    p.add_argument("--candidates", type=int, default=100)
    p.add_argument("--suites", nargs="+", default=["offline", "online", "test"])
    args = p.parse_args()
    cfg = load_config(args.config)
    cache = ExpertCache(cfg.scenario)
    result: dict[str, dict[str, dict[str, int]]] = {}
    for name in args.suites:
        suite = load_suite(name)
        per: dict[str, Counter[str]] = defaultdict(Counter)
        for k in tqdm(range(args.candidates), desc=name, unit="scenario"):
            sc = suite.candidate(k)
            log = cache.get(sc)
            per[sc.template]["candidates"] += 1
            per[sc.template]["admitted"] += int(cache.admits(sc))
            per[sc.template][f"expert_{log.reason}"] += 1
        result[name] = {t: dict(c) for t, c in sorted(per.items())}
        total = sum(c["admitted"] for c in per.values())
        print(
            f"{name}: {total}/{args.candidates} admitted; "
            + "; ".join(f"{t} {dict(c)}" for t, c in sorted(per.items()))
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
