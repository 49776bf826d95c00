"""The paper's experiments: train every row that learns, with each seed, then evaluate every row.

    python -m distributed.experiments configs/experiments/table1.yaml --out runs/results [--address auto]
    python -m distributed.experiments configs/experiments/table*.yaml --out runs/results --dry-run

A spec names a base config, the seeds and the rows of one table; a row is a policy (a variant name,
`idm` or `dipp`), optionally an attention predictor whose offline model replaces ours (`predictor:
mtr`: checkpoints/offline_mtr.pt), plus `--set` overrides for its evaluation and `train_set`
overrides for its training (`training.reward_scale=0.25`: a training run of its own). Rows that learn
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
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from common.config import ATTENTION_PREDICTORS, Config, ConfigError
from common.loading import load_config
from common.variants import VARIANTS
from distributed.launch import offline_checkpoint
from distributed.recorded import ROOT, run_recorded, total_hours
from distributed.series import series_folder, up_to_date
from learner.checkpoint import load_checkpoint

FIXED = {"idm": (), "dipp": ("--predictor", "checkpoint", "--checkpoint", str(offline_checkpoint()))}
"""Policies that learn nothing online, with the evaluation arguments they need (DIPP plans on the
offline model's predictions)."""


@dataclass(frozen=True)
class Row:
    name: str
    """The paper's name for the row (Table I method, Table II option length, Table III threshold)."""
    policy: str
    """A variant name (common/variants.py) or a fixed policy (FIXED: `idm`, `dipp`)."""
    set: tuple[str, ...] = ()
    """Config overrides for this row's evaluation (planner settings); training never sees them."""
    predictor: str | None = None
    """`mtr` or `gameformer`: the row predicts with that offline model (and its Q learns on top)."""
    train_set: tuple[str, ...] = ()
    """Config overrides for this row's training (e.g. `training.reward_scale=0.25`): a run of its own."""

    @property
    def trains(self) -> bool:
        v = VARIANTS.get(self.policy)
        return v is not None and (v.train_q or v.train_belief)

    @property
    def tunes(self) -> bool:
        """Whether its evaluations plan at its run's tuned tau (a trained DQN prior)."""
        return self.trains and VARIANTS[self.policy].prior == "q"

    @property
    def run(self) -> str:
        """What names its training run (and its evaluations): the policy, the predictor if any, and
        the training overrides if any."""
        return self.policy + (f"-{self.predictor}" if self.predictor else "") + _suffix(self.train_set)


def _suffix(overrides: tuple[str, ...]) -> str:
    """`_KEY-VALUE` per override, the key without its section: what names a run or evaluation."""
    return "".join("_" + re.sub(r"[^A-Za-z0-9.]+", "-", s.split(".", 1)[-1]) for s in overrides)


@dataclass(frozen=True)
class Spec:
    name: str
    config: Path
    seeds: tuple[int, ...]
    rows: tuple[Row, ...]
    paper: dict[str, dict[str, float]] = field(default_factory=dict)
    """The paper's numbers per row name, printed beside ours."""
    curves: tuple[str, ...] = ()
    """Variants that learn nothing but are also run through the launcher, for the training-curve
    figure only: the same exploration schedule without learning, the control for the others."""
    series: tuple[str, ...] = ()
    """Rows whose training runs' kept weights are evaluated as a paired series (`distributed.series`)."""
    control: str | None = None
    """The row that learns nothing whose evaluation the series are paired with."""
    series_steps: int | None = None
    """Env steps the series rows' runs train for (None: the config's `training.online_steps`)."""


ROW_KEYS = {"row", "policy", "set", "predictor", "train_set"}
SPEC_KEYS = {"config", "seeds", "rows", "paper", "curves", "series"}
SERIES_KEYS = {"rows", "control"}
SERIES_OPTIONAL = {"steps"}


def load_spec(path: Path) -> Spec:
    """A spec YAML; unknown keys, unknown policies and duplicate rows are errors naming the file."""
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a spec is a mapping with keys {sorted(SPEC_KEYS)}")
    if extra := set(data) - SPEC_KEYS:
        raise ConfigError(f"{path}: unknown key(s) {sorted(extra)} (known: {sorted(SPEC_KEYS)})")
    rows = []
    for i, r in enumerate(data.get("rows") or []):
        if not isinstance(r, dict) or (extra := set(r) - ROW_KEYS) or not {"row", "policy"} <= set(r):
            raise ConfigError(
                f"{path}: rows[{i}] needs 'row' and 'policy' (and optionally 'set', 'predictor', 'train_set'), "
                f"got {r!r}"
            )
        if r["policy"] not in VARIANTS and r["policy"] not in FIXED:
            known = ", ".join([*FIXED, *VARIANTS])
            raise ConfigError(f"{path}: rows[{i}]: unknown policy {r['policy']!r} (known: {known})")
        sets, train_sets = (tuple(str(s) for s in r.get(k) or ()) for k in ("set", "train_set"))
        row = Row(str(r["row"]), r["policy"], sets, r.get("predictor"), train_sets)
        if train_sets and not row.trains:
            raise ConfigError(f"{path}: rows[{i}]: train_set on {row.policy!r}, which does not train")
        if row.predictor is not None:
            if row.predictor not in ATTENTION_PREDICTORS:
                raise ConfigError(
                    f"{path}: rows[{i}]: unknown predictor {row.predictor!r} (known: {ATTENTION_PREDICTORS})"
                )
            v = VARIANTS.get(row.policy)
            if v is None or v.train_belief:
                raise ConfigError(
                    f"{path}: rows[{i}]: predictor {row.predictor!r} needs a variant that keeps the offline "
                    f"model (online belief learning is defined for our decoder only), not {row.policy!r}"
                )
        rows.append(row)
    if not rows:
        raise ConfigError(f"{path}: no rows")
    if len({r.name for r in rows}) != len(rows):
        raise ConfigError(f"{path}: duplicate row names")
    seeds = tuple(int(s) for s in data.get("seeds") or (0,))
    paper = {str(k): {str(m): float(x) for m, x in v.items()} for k, v in (data.get("paper") or {}).items()}
    if unknown := set(paper) - {r.name for r in rows}:
        raise ConfigError(f"{path}: paper numbers for unknown rows {sorted(unknown)}")
    curves = tuple(str(c) for c in data.get("curves") or ())
    if bad := [c for c in curves if c not in VARIANTS]:
        raise ConfigError(f"{path}: curves: unknown variant(s) {bad} (known: {', '.join(VARIANTS)})")
    series, control, steps = load_series(path, data.get("series"), rows)
    config = Path(data.get("config", "configs/experiments/results.yaml"))
    config = config if config.is_absolute() else ROOT / config
    return Spec(path.stem, config, seeds, tuple(rows), paper, curves, series, control, steps)


def load_series(path: Path, data: object, rows: list[Row]) -> tuple[tuple[str, ...], str | None, int | None]:
    """A spec's `series: {rows: [...], control: ROW, steps: N}`: rows that train, evaluated as
    trained (no `set`), a row that learns nothing, and optionally the series runs' env steps."""
    if data is None:
        return (), None, None
    if not isinstance(data, dict) or not SERIES_KEYS <= set(data) <= SERIES_KEYS | SERIES_OPTIONAL:
        raise ConfigError(
            f"{path}: series is a mapping with keys {sorted(SERIES_KEYS)} (and optionally "
            f"{sorted(SERIES_OPTIONAL)}), got {data!r}"
        )
    steps = data.get("steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0):
        raise ConfigError(f"{path}: series: steps is a positive number of env steps, got {steps!r}")
    by_name = {r.name: r for r in rows}
    names = tuple(str(n) for n in data["rows"] or ())
    for name in names:
        row = by_name.get(name)
        if row is None or not row.trains or row.set:
            raise ConfigError(f"{path}: series: {name!r} is not a row that trains and is evaluated as trained")
    control = by_name.get(str(data["control"]))
    if control is None or control.trains:
        raise ConfigError(f"{path}: series: control {data['control']!r} is not a row that learns nothing")
    return names, control.name, steps


def spec_config(spec: Spec) -> Config:
    return load_config(spec.config)


def row_seeds(spec: Spec, row: Row) -> tuple[int, ...]:
    """Seeds only change what learns; a row that learns nothing is played once."""
    return spec.seeds if row.trains else spec.seeds[:1]


def trained_policies(spec: Spec) -> list[str]:
    """The variants of the spec's rows that learn with our predictor and the base config, once
    each, in row order (Fig. 4's curves)."""
    return list(dict.fromkeys(r.policy for r in spec.rows if r.trains and r.predictor is None and not r.train_set))


def trainings(spec: Spec) -> list[Row]:
    """One row per training run the spec needs (its learning rows, then the curves' controls)."""
    learning = {r.run: r for r in spec.rows if r.trains}
    return [*learning.values(), *(Row(c, c) for c in spec.curves if c not in learning)]


def train_dir(out: Path, run: str, seed: int) -> Path:
    return out / "train" / f"{run}-s{seed}"


def tuned_checkpoint(run: Path) -> Path:
    """A trained run's last checkpoint at the tau chosen for it on held-out scenarios."""
    return run / "checkpoints" / "tuned.pt"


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


def eval_dir(out: Path, row: Row, seed: int) -> Path:
    return out / "eval" / f"{row.run}{_suffix(row.set)}-s{seed}"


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
        for row in (r for r in spec.rows if r.name in spec.series and spec.series_steps):
            out[row.run] = max(out.get(row.run, 0), int(spec.series_steps or 0))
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


def control_evaluation(spec: Spec, out: Path) -> Path:
    """The evaluation the spec's series are paired with: its control row's (played once)."""
    row = next(r for r in spec.rows if r.name == spec.control)
    return eval_dir(out, row, row_seeds(spec, row)[0])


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
