"""The paper's experiments: train every row that learns, with each seed, then evaluate every row.

    python -m distributed.experiments configs/experiments/table1.yaml --out runs/results [--address auto]
    python -m distributed.experiments configs/experiments/table*.yaml --out runs/results --dry-run

A spec (`distributed.specs`) names a base config, the seeds and the rows of one table; a row is a
policy (a variant name, `idm` or `dipp`), optionally an attention predictor whose offline model
replaces ours (`predictor: mtr`: checkpoints/offline_mtr.pt), plus `--set` overrides for its
evaluation and `train_set` overrides for its training (`training.reward_scale=0.25`: a training
run of its own). Rows that learn
are trained with the distributed launcher once per seed into OUT/train/POLICY[-PREDICTOR][_KEY-VALUE]-sSEED, shared
by every table that names the same training; a stopped run is resumed, a finished one skipped.
Each (row, seed) is then evaluated on the config's suite into OUT/eval/NAME/report.json, where NAME
encodes the policy, predictor, overrides and seed, so the same evaluation named by two tables runs
once. A row that learns nothing (IDM, DIPP, MCTS
with the offline model) is deterministic for a scenario set and is evaluated once. A row whose
belief learns online, evaluated with the planner as trained (no `set`), also records the offline
model it started from on the same steps (`--compare-offline`), so the belief is compared with it on
the same scenes.

A trained row whose search has the DQN prior is evaluated at the tau `distributed.tune_prior`
chooses for its run on held-out `online` scenarios (TRAIN_RUN/checkpoints/tuned.pt, tuned again
when the run has trained further), never at the trained tau.

A spec's `series: {rows: [...], control: ROW, steps: N}` also evaluates the weights those rows'
runs kept (`training.keep_steps`) on the same scenarios, each paired with the run's start and with
the control row's evaluation (`python -m distributed.series`), into TRAIN_RUN/series/. With
`steps`, those runs train for N env steps (a longer schedule than the config's, for every table
of the same invocation that names the run) without greedy probes: their kept weights, evaluated
on the suite, are what the probes would have measured on fewer scenarios. A run's schedule is set
when it starts (its exploration decays over it): a run that stopped short of its target is resumed
on its own schedule, and one whose schedule is shorter than the target is refused, to be moved
away and trained afresh. An evaluation is redone when its run trained further.

`python -m distributed.results` turns the reports into docs/results/ (tables, findings, plots).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from common.config import ConfigError
from common.variants import VARIANTS
from distributed.launch import offline_checkpoint
from distributed.recorded import run_recorded, total_hours
from distributed.series import series_folder, up_to_date
from distributed.specs import (
    FIXED,
    Row,
    Spec,
    control_evaluation,
    eval_dir,
    load_spec,
    row_seeds,
    spec_config,
    train_dir,
    trainings,
    tuned_checkpoint,
)
from learner.checkpoint import load_checkpoint


def tuned_up_to_date(run: Path) -> bool:
    """Whether the run's tuned copy was made from its last checkpoint as it is now."""
    tuned, last = tuned_checkpoint(run), run / "checkpoints" / "last.pt"
    return tuned.is_file() and last.is_file() and tuned.stat().st_mtime_ns >= last.stat().st_mtime_ns


def tune_command(spec: Spec, row: Row, seed: int, out: Path, args: argparse.Namespace) -> list[str]:
    run = train_dir(out, row.run, seed)
    cmd = [sys.executable, "-m", "distributed.tune_prior", "--checkpoint", str(run / "checkpoints" / "last.pt")]
    cmd += ["--out", str(tuned_checkpoint(run)), "--num-actors", str(args.num_actors)]
    # under the spec's config, so the held-out scenarios follow its runs' training ones (as their series')
    cmd += ["--config", str(spec.config)]
    return cmd + (["--address", args.address] if args.address else [])


def require_offline(row: Row) -> Path:
    """The row's offline model, or an error saying how to make it."""
    path = offline_checkpoint(row.predictor)
    if not path.is_file():
        raise ConfigError(
            f"{path.name} not found: train it with `python -m distributed.offline --config configs/default.yaml "
            f"--set model.predictor={row.predictor} --out runs/offline_{row.predictor}` and export "
            f"checkpoints/last.pt with `python -m learner.export ... checkpoints/{path.name} --half`"
        )
    return path


def trained_steps(run: Path) -> int:
    """Env steps the run last reported (its status.json), 0 for a run without a checkpoint."""
    status = run / "status.json"
    if not (run / "checkpoints" / "last.pt").is_file() or not status.is_file():
        return 0
    return int(json.loads(status.read_text()).get("env_steps", 0))


def run_schedule(run: Path) -> int:
    """The env steps a started run trains for: its status.json, or the config its last checkpoint
    stores (a status written before the field)."""
    status = json.loads((run / "status.json").read_text())
    if "online_steps" in status:
        return int(status["online_steps"])
    return load_checkpoint(run / "checkpoints" / "last.pt").config.training.online_steps


def require_schedule(run: Path, target: int) -> None:
    """Refuse to resume a run towards `target` env steps that its own schedule stops short of."""
    own = run_schedule(run)
    if own < target:
        raise ConfigError(
            f"{run} trains for {own:,} env steps and the plan needs {target:,}: a resumed run keeps the "
            "schedule its exploration decays over, so move it away to train it afresh"
        )


def schedules(specs: list[Spec]) -> dict[str, int]:
    """Env steps per training run name where a spec's series sets them (the longest, where two do)."""
    out: dict[str, int] = {}
    for spec in specs:
        steps = spec.series_steps
        if steps is None:
            continue
        for row in (r for r in spec.rows if r.name in spec.series):
            out[row.run] = max(out.get(row.run, 0), steps)
    return out


def train_command(
    spec: Spec, row: Row, seed: int, out: Path, args: argparse.Namespace, steps: int | None = None
) -> list[str]:
    """The launcher's command for the row's run: resumed where it stopped, on its own schedule, or
    fresh; `steps`, a series' schedule, sets a fresh run's length and turns its probes off."""
    run = train_dir(out, row.run, seed)
    cluster = ["--address", args.address] if args.address else ["--num-cpus", str(args.num_cpus)]
    common = ["--num-actors", str(args.num_actors), *cluster, "--no-progress"]
    if (run / "checkpoints" / "last.pt").is_file():
        return [sys.executable, "-m", "distributed.launch", "--resume", str(run), *common]
    schedule = ["--set", f"training.online_steps={steps}", "--set", "training.probe_every_steps=0"] if steps else []
    model = ["--set", f"model.predictor={row.predictor}", "--init", str(require_offline(row))] if row.predictor else []
    sets = [a for s in row.train_set for a in ("--set", s)]
    return [
        sys.executable, "-m", "distributed.launch", "--config", str(spec.config), "--variant", row.policy,
        "--set", f"seed={seed}", *sets, *schedule, *model, "--out", str(run), *common,
    ]  # fmt: skip


def eval_command(spec: Spec, row: Row, seed: int, out: Path, args: argparse.Namespace) -> list[str]:
    cmd = [sys.executable, "-m", "distributed.evaluate", "--config", str(spec.config), "--policy", row.policy]
    if row.policy in VARIANTS:
        run = train_dir(out, row.run, seed)
        if not row.trains:
            ckpt = require_offline(row)
        else:
            ckpt = tuned_checkpoint(run) if row.tunes else run / "checkpoints" / "last.pt"
        cmd += [*(("--predictor", row.predictor) if row.predictor else ()), "--checkpoint", str(ckpt)]
        if row.trains and VARIANTS[row.policy].belief != "offline" and not row.set:
            cmd += ["--compare-offline", str(require_offline(row))]
    else:
        cmd += FIXED[row.policy]
    for s in (f"seed={seed}", *row.set):
        cmd += ["--set", s]
    cmd += ["--num-actors", str(args.num_actors), "--out", str(eval_dir(out, row, seed)), "--no-progress"]
    if args.address:
        cmd += ["--address", args.address]
    return cmd


def evaluated(out: Path, row: Row, seed: int, planned: set[Path]) -> bool:
    """Whether the row's evaluation for `seed` is done and of its run as it is now: not trained
    or tuned again by this plan (`planned`), nor since the report was written."""
    report = eval_dir(out, row, seed) / "report.json"
    if not report.is_file():
        return False
    if not row.trains:
        return True
    run = train_dir(out, row.run, seed)
    if run in planned or tuned_checkpoint(run) in planned:
        return False
    ckpt = tuned_checkpoint(run) if row.tunes else run / "checkpoints" / "last.pt"
    return not ckpt.is_file() or report.stat().st_mtime_ns >= ckpt.stat().st_mtime_ns


def series_command(spec: Spec, row: Row, seed: int, out: Path, args: argparse.Namespace) -> list[str]:
    control = control_evaluation(spec, out) / "report.json"
    cmd = [sys.executable, "-m", "distributed.series", str(train_dir(out, row.run, seed)), "--config", str(spec.config)]
    cmd += ["--policy", row.policy, "--control", str(control), "--num-actors", str(args.num_actors), "--no-progress"]
    return cmd + (["--address", args.address] if args.address else [])


def plan(specs: list[Spec], out: Path, args: argparse.Namespace) -> list[tuple[str, list[str], Path]]:
    """The commands still to run, in order (all training first, seed by seed), without duplicates."""
    todo: list[tuple[str, list[str], Path]] = []
    seen: set[Path] = set()
    long = schedules(specs)
    for seed in sorted({s for spec in specs for s in spec.seeds}):
        for spec in specs:
            for row in trainings(spec):
                run = train_dir(out, row.run, seed)
                target = long.get(row.run, spec_config(spec).training.online_steps)
                if seed not in spec.seeds or run in seen or trained_steps(run) >= target:
                    continue
                if trained_steps(run):
                    require_schedule(run, target)
                seen.add(run)
                command = train_command(spec, row, seed, out, args, long.get(row.run))
                todo.append((f"train {row.run} seed {seed}", command, run))
    # each trained DQN prior's tau, before anything evaluates the run
    for seed in sorted({s for spec in specs for s in spec.seeds}):
        for spec in specs:
            for row in (r for r in trainings(spec) if r.tunes and seed in spec.seeds):
                run = train_dir(out, row.run, seed)
                if tuned_checkpoint(run) in seen or tuned_up_to_date(run):
                    continue
                seen.add(tuned_checkpoint(run))
                todo.append((f"tune {row.run} seed {seed}", tune_command(spec, row, seed, out, args), run))
    # seed by seed, so that a partial set already holds every row once
    for seed in sorted({s for spec in specs for s in spec.seeds}):
        for spec in specs:
            for row in spec.rows:
                if seed not in row_seeds(spec, row):
                    continue
                d = eval_dir(out, row, seed)
                if d in seen or evaluated(out, row, seed, seen):
                    continue
                seen.add(d)
                what = f"evaluate {spec.name} '{row.name}' seed {seed}"
                todo.append((what, eval_command(spec, row, seed, out, args), d))
    # then the series, after the control's evaluation
    for spec in specs:
        evaluation = spec_config(spec).evaluation
        for row in (r for r in spec.rows if r.name in spec.series):
            for seed in spec.seeds:
                run = train_dir(out, row.run, seed)
                folder = series_folder(run, row.policy, evaluation.suite, evaluation.episodes)
                if folder in seen or up_to_date(run, folder):
                    continue
                seen.add(folder)
                what = f"series {spec.name} '{row.name}' seed {seed}"
                todo.append((what, series_command(spec, row, seed, out, args), run / "series"))
    return todo


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.experiments", description=__doc__)
    p.add_argument("specs", nargs="+", type=Path, help="experiment specs (configs/experiments/table*.yaml)")
    p.add_argument("--out", type=Path, required=True, help="where training runs and evaluations go")
    p.add_argument("--num-actors", type=int, default=2, help="rollout / evaluation actors per run")
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs of each private Ray (without --address)")
    p.add_argument("--address", default=None, help="a running Ray cluster for every run ('auto')")
    p.add_argument("--dry-run", action="store_true", help="print the commands still to run, run nothing")
    args = p.parse_args(argv)
    try:
        specs = [load_spec(s) for s in args.specs]
        todo = plan(specs, args.out.resolve(), args)
    except (ConfigError, OSError, yaml.YAMLError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{len(todo)} command(s) to run; {total_hours(args.out):.2f} h of commands recorded so far", file=sys.stderr)
    for i, (what, cmd, target) in enumerate(todo, 1):
        print(f"[{i}/{len(todo)}] {what}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
        if args.dry_run:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        rc, stopped = run_recorded(cmd, target.with_name(target.name + ".log"), args.out, what)
        if stopped:
            print(f"stopped during '{what}' (exit {rc}); re-run the same command to go on", file=sys.stderr)
            return 143
        if rc != 0:
            print(
                f"error: '{what}' exited with {rc}; see {target}.log (re-run the same command to go on)",
                file=sys.stderr,
            )
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
