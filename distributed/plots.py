"""Figures: training curves (the paper's Fig. 4) from the runs' TensorBoard logs, and a qualitative
comparison of two models on one scenario (the paper's Fig. 5).

    python -m distributed.plots fig5 --config C --policy NAME CKPT --policy NAME CKPT \
        (--scenario intersection:900000 --steps 30 40 50 | --select-from REPORT_A REPORT_B) --out PNG

`--select-from` picks the scenario and steps by a rule (`select_fig5`) from the two policies'
evaluation reports, so the figure is not chosen by eye.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on servers
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from actors.scenarios import Scenario  # noqa: E402
from common.config import Config  # noqa: E402
from common.variants import get_variant  # noqa: E402
from distributed.probe import probe_bin, read_probes  # noqa: E402


def episode_series(run: Path) -> dict[str, np.ndarray]:
    """Per training episode: the env step it ended at, its reward and success (TensorBoard train/*)."""
    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    if "train/success" not in acc.Tags()["scalars"]:
        raise ValueError(f"{run}: no train/success scalars (did the run finish an episode?)")
    reward, success = acc.Scalars("train/reward"), acc.Scalars("train/success")
    return {
        "step": np.array([e.step for e in success], dtype=float),
        "reward": np.array([e.value for e in reward], dtype=float),
        "success": np.array([e.value for e in success], dtype=float),
    }


def probe_series(run: Path) -> dict[str, np.ndarray] | None:
    """Per greedy probe of a run (`probes.jsonl`: fixed held-out scenarios, no exploration): the env
    step it ran at, its mean reward and success; None for a run without probes."""
    rows = read_probes(run)
    if not rows:
        return None
    return {
        "step": np.array([r["env_steps"] for r in rows], dtype=float),
        "reward": np.array([r["reward"] for r in rows], dtype=float),
        "success": np.array([r["success"] for r in rows], dtype=float),
    }


def group_means(values: np.ndarray, groups: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean of `values` over the entries of each label in `groups`; NaN for a label with none."""
    return np.array([values[groups == g].mean() if (groups == g).any() else np.nan for g in labels])


def series_curves(learned: dict[str, list[dict[str, Any]]], png: Path) -> None:
    """What learning changes (`distributed.series.over_seeds` per row): success and reward of each
    kept checkpoint minus the run's start, paired on the same scenarios, ± one standard error,
    against env steps; the dashed line of each row's colour is the control that learns nothing,
    on the same scale (its difference to the same starts)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, rows in learned.items():
        x = [float(np.mean(r["env_steps"])) for r in rows]
        for ax, key in zip(axes, ("reward", "success"), strict=True):
            d = [r[f"{key}_vs_start"]["difference"] for r in rows]
            se = [r[f"{key}_vs_start"]["se"] for r in rows]
            line = ax.errorbar(x, d, yerr=se, marker="o", capsize=3, label=name)
            if f"{key}_vs_control" in rows[0]:  # control - start = (row - start) - (row - control)
                level = rows[0][f"{key}_vs_start"]["difference"] - rows[0][f"{key}_vs_control"]["difference"]
                ax.axhline(level, ls="--", lw=1, color=line.lines[0].get_color())
    for ax, title in zip(axes, ("episodic reward − start", "success rate − start"), strict=True):
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xlabel("environment steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Kept weights paired with the run's start on the same scenarios (dashed: the control), ± s.e.")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def training_curves(
    runs: Path, policies: list[str], seeds: tuple[int, ...], png: Path, probe_every: int, bins: int = 10
) -> dict[str, Any]:
    """Reward and success against env steps, mean and spread over seeds: from the greedy probes
    where every run has them (the honest curve: fixed held-out scenarios, no exploration), each
    at the multiple of `probe_every` it stands for (`probe_bin`; a probe skipped while the previous
    one still ran leaves its seed out of that point, nothing is interpolated: `seeds_per_point`
    says how many seeds each point has), else from the training episodes, binned by env steps."""
    dirs = {p: [runs / "train" / f"{p}-s{s}" for s in seeds] for p in policies}
    probes = {p: [probe_series(d) for d in ds] for p, ds in dirs.items()}
    use_probes = probe_every > 0 and all(series is not None for ps in probes.values() for series in ps)
    if use_probes:
        data = {p: [s for s in ps if s is not None] for p, ps in probes.items()}
        for ps in data.values():
            for run_probes in ps:
                run_probes["group"] = np.array([probe_bin(x, probe_every) for x in run_probes["step"]])
        labels = np.unique(np.concatenate([s["group"] for ps in data.values() for s in ps]))
        centres = labels * float(probe_every)
    else:
        data = {p: [episode_series(d) for d in ds] for p, ds in dirs.items()}
        top = max(float(s["step"].max()) for ps in data.values() for s in ps)
        edges = np.linspace(0.0, top, bins + 1)
        for ps in data.values():
            for run_episodes in ps:
                run_episodes["group"] = np.digitize(run_episodes["step"], edges[1:-1])
        labels = np.arange(bins)
        centres = (edges[:-1] + edges[1:]) / 2
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    out: dict[str, Any] = {
        "env_steps": centres.tolist(),
        "seeds": list(seeds),
        "source": "probes" if use_probes else "episodes",
    }
    for p, series in data.items():
        out[p] = {}
        for ax, key in zip(axes, ("reward", "success"), strict=True):
            # a seed without a probe at a point, or an episode in a bin, stays NaN there
            curves = np.stack([group_means(s[key], s["group"], labels) for s in series])
            if use_probes:
                out[p]["seeds_per_point"] = np.isfinite(curves).sum(0).tolist()
            with warnings.catch_warnings():  # a bin no seed reached stays NaN, and is not drawn
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            out[p][key] = {"mean": mean.tolist(), "std": std.tolist()}
            v = get_variant(p)
            ax.plot(centres, mean, label=v.row + ("" if v.train_q or v.train_belief else " (control: learns nothing)"))
            ax.fill_between(centres, mean - std, mean + std, alpha=0.2)
    what = "greedy probes on fixed held-out scenarios" if use_probes else "training episodes"
    for ax, title in zip(axes, ("average episodic reward", "average success rate"), strict=True):
        ax.set_xlabel("environment steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{what[0].upper()}{what[1:]}, mean ± std over {len(seeds)} seeds")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)
    return out


def figure5(models: list[tuple[str, Path, Config]], scenario: Scenario, steps: list[int], png: Path) -> dict[str, Any]:
    """One row per (policy, checkpoint, its config), one column per step: the scene as that policy
    drove it, zoomed on the ego and the tracked agents near it, every mode as opaque as its
    probability and the ego's searched plan. Returns each row's episode outcome."""
    from actors.env import DrivingEnv
    from actors.episode import run_episode
    from actors.expert import ExpertCache
    from actors.planner.macro_actions import plan_trajectory
    from actors.render import SHOWN_STEPS, draw_scene, focus, lane_outlines
    from distributed.evaluate import build_policy
    from learner.models.networks import InferenceSettings

    InferenceSettings(threads=1).apply()
    fig, axes = plt.subplots(len(models), len(steps), figsize=(3.2 * len(steps), 3.4 * len(models)), squeeze=False)
    first = models[0][2]
    env = DrivingEnv(first, None, expert_cache=ExpertCache(first.scenario))
    outcomes: dict[str, Any] = {}
    lanes: list[Any] = []  # the same road in every row
    for r, (policy_name, ckpt, cfg) in enumerate(models):
        policy, predictor, _ = build_policy(cfg, policy_name, None, ckpt)

        def draw(
            env: DrivingEnv,
            info: dict[str, Any],
            r: int = r,
            name: str = policy_name,
            policy: Any = policy,
            cfg: Config = cfg,
        ) -> None:
            step = info["scene"].step
            if not lanes:
                lanes.extend(lane_outlines(env))
            if step in steps:
                scene, pred = info["scene"], info.get("prediction")
                searched = getattr(policy, "searched", None)  # None for a decision that did not search
                plan = None
                if searched is not None:
                    t_o = cfg.planner.option_length
                    path = plan_trajectory(scene.path, scene.s, scene.l, scene.speed, searched.sequence, t_o, scene.dt)
                    plan = path[:SHOWN_STEPS]
                title = f"{name}  t = {step / 10:.1f} s"
                view = focus(scene, pred, plan)
                draw_scene(axes[r, steps.index(step)], env, scene, pred, title, lanes, plan, view)

        result = run_episode(env, policy, scenario, predictor, draw)
        outcomes[policy_name] = {"reason": result.reason, "steps": result.steps, "reward": result.reward}
        for c, step in enumerate(steps):
            if step >= result.steps:
                axes[r, c].set_axis_off()
    fig.suptitle(
        f"{scenario}: every predicted mode (5 s) as opaque as its probability, the most likely one's "
        "labelled; the ego (red) and its searched plan (dashed)",
        fontsize=9,
    )
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=130)
    plt.close(fig)
    return outcomes


FIG5_LEAD_STEPS = (30, 20, 10)
"""Fig. 5's panels under the selection rule: 3, 2 and 1 s before the earlier of the two episodes ends."""


def select_fig5(report_a: dict[str, Any], report_b: dict[str, Any]) -> tuple[Scenario, list[int]]:
    """Fig. 5's scenario by rule, not by eye, from two evaluations of the same suite: the first
    scenario in suite order whose outcome differs between them (one arrives, the other collides,
    leaves the road or times out); failing that, the first whose episode lengths differ most.
    The panels show `FIG5_LEAD_STEPS` before the earlier end (from step 0 if that is sooner)."""
    rows_a = {r["scenario"]: r for r in report_a["scenarios"]}
    shared = [r for r in report_b["scenarios"] if r["scenario"] in rows_a]
    if not shared:
        raise ValueError("the two reports share no scenario")
    pairs = [(rows_a[r["scenario"]], r) for r in shared]
    differ = [(a, b) for a, b in pairs if a["reason"] != b["reason"]]
    a, b = differ[0] if differ else max(pairs, key=lambda ab: abs(ab[0]["steps"] - ab[1]["steps"]))
    end = min(a["steps"], b["steps"])
    template, _, seed = a["scenario"].partition(":")
    return Scenario(template, int(seed)), sorted({max(0, end - lead) for lead in FIG5_LEAD_STEPS})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.plots", description=__doc__)
    sub = p.add_subparsers(dest="figure", required=True)
    f5 = sub.add_parser("fig5", help="offline vs online model on one scenario")
    f5.add_argument("--config", type=Path, default=None)
    f5.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    f5.add_argument("--policy", nargs=2, action="append", required=True, metavar=("VARIANT", "CHECKPOINT"))
    which = f5.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", help="TEMPLATE:SEED, e.g. intersection:900000")
    which.add_argument(
        "--select-from",
        nargs=2,
        type=Path,
        metavar=("REPORT_A", "REPORT_B"),
        help="two evaluations' report.json: the scenario and steps by `select_fig5`'s rule",
    )
    f5.add_argument("--steps", type=int, nargs="+", default=[30, 40, 50], help="with --scenario")
    f5.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    from actors.scenarios import TEMPLATES
    from common.config import ConfigError
    from learner.checkpoint import CheckpointError, run_config

    try:
        if args.select_from is not None:
            scenario, steps = select_fig5(*(json.loads(Path(f).read_text()) for f in args.select_from))
        else:
            template, _, seed = args.scenario.partition(":")
            if template not in TEMPLATES or not seed.isdigit():
                raise ConfigError(f"--scenario must be TEMPLATE:SEED with TEMPLATE one of {sorted(TEMPLATES)}")
            scenario, steps = Scenario(template, int(seed)), sorted(args.steps)
        # each row under the model keys its own checkpoint stores where the config leaves them
        # unset (its tuned tau among them), as `distributed.evaluate` would play it
        models = [(name, Path(ckpt), run_config(args.config, args.set, Path(ckpt))) for name, ckpt in args.policy]
        outcomes = figure5(models, scenario, steps, args.out)
    except (ConfigError, CheckpointError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"figure": str(args.out), "scenario": str(scenario), "steps": steps, "episodes": outcomes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
