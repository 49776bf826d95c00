"""An experiment spec (one table of the paper) and where its runs and evaluations live.

A spec names a base config, the seeds and the rows of one table; a row is a policy (a variant name,
`idm` or `dipp`), optionally an attention predictor whose offline model replaces ours (`predictor:
mtr`), plus `--set` overrides for its evaluation and `train_set` overrides for its training (a
run of its own), and optionally the rows evaluated as a paired series and their schedule.
`distributed.experiments` runs them; `distributed.results` reads what they wrote.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from common.config import ATTENTION_PREDICTORS, Config, ConfigError
from common.loading import load_config
from common.variants import VARIANTS
from distributed.launch import offline_checkpoint
from distributed.recorded import ROOT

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


def eval_dir(out: Path, row: Row, seed: int) -> Path:
    return out / "eval" / f"{row.run}{_suffix(row.set)}-s{seed}"


def control_evaluation(spec: Spec, out: Path) -> Path:
    """The evaluation the spec's series are paired with: its control row's (played once)."""
    row = next(r for r in spec.rows if r.name == spec.control)
    return eval_dir(out, row, row_seeds(spec, row)[0])
