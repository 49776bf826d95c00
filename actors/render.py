"""Top-down frames of an episode: the road, the vehicles, every predicted mode of each tracked agent
drawn as opaque as it is likely (the most likely one labelled with its probability), and the ego's
plan (the paper's Fig. 5).

Drawn with matplotlib from highway-env's own road network and the public `Scene`, so a frame shows
exactly what the planner was given; highway-env's pygame renderer cannot overlay predictions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on servers
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from highway_env.road.lane import StraightLane  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from PIL import Image  # noqa: E402

from actors.env import DrivingEnv, Scene  # noqa: E402
from actors.predictors import Prediction  # noqa: E402

VIEW_M = 45.0
"""Half-width of the view around the ego."""
SHOWN_STEPS = 50
"""Predicted steps drawn: 5 s at 10 Hz, as in the paper's figure."""
FOCUS_M = 30.0
"""A focused view (`focus`) holds the ego's plan and the tracked agents this close to the ego, with
their most likely mode's first `FOCUS_STEPS`."""
FOCUS_STEPS = 20
FOCUS_PAD_M = 8.0
"""Margin around what a focused view holds; its half-width is at least twice this."""
MIN_OPACITY = 0.08
"""A mode's line is as opaque as its probability, and never fainter than this."""


def lane_outlines(env: DrivingEnv) -> list[tuple[NDArray[np.float64], NDArray[np.float64], bool]]:
    """(left edge, right edge, on ego route) of every lane, sampled every metre."""
    out = []
    for lane, on_route in env.sim.lanes():
        # a straight lane needs its two ends (highway lanes are kilometres long); curves every metre
        n = 2 if isinstance(lane, StraightLane) else max(2, int(lane.length) + 1)
        s = np.linspace(0.0, float(lane.length), n)
        half = float(lane.width) / 2
        left = np.array([lane.position(si, half) for si in s])
        right = np.array([lane.position(si, -half) for si in s])
        out.append((left, right, on_route))
    return out


def box(pose: NDArray[np.float64], size: NDArray[np.float64]) -> NDArray[np.float64]:
    """Corners of a vehicle's rectangle in the world frame."""
    (x, y, h), (length, width) = pose, size
    c, s = np.cos(h), np.sin(h)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def focus(scene: Scene, pred: Prediction | None, plan: NDArray[np.float64] | None) -> tuple[float, float, float]:
    """(x, y, half-width) of a square view on what matters: the ego, its plan, and the tracked
    agents within `FOCUS_M` of it, with their next 2 s; at most `VIEW_M`, the ego always inside."""
    ego = scene.agents.pose[0, :2]
    points = [ego[None]]
    if plan is not None:
        points.append(plan[:SHOWN_STEPS, :2])
    if pred is not None:
        best = pred.probs.argmax(axis=1)
        for a in np.flatnonzero(np.linalg.norm(pred.pose[:, :2] - ego, axis=-1) <= FOCUS_M):
            points += [pred.pose[a, None, :2], pred.traj[a, best[a], :FOCUS_STEPS, :2]]
    xy = np.concatenate(points)
    low, high = xy.min(axis=0), xy.max(axis=0)
    half = min(VIEW_M, max(float((high - low).max()) / 2 + FOCUS_PAD_M, 2 * FOCUS_PAD_M))
    centre = np.clip((low + high) / 2, ego - (half - FOCUS_PAD_M), ego + (half - FOCUS_PAD_M))
    return float(centre[0]), float(centre[1]), half


def draw_scene(
    ax: Axes,
    env: DrivingEnv,
    scene: Scene,
    pred: Prediction | None,
    title: str = "",
    lanes: list[tuple[NDArray[np.float64], NDArray[np.float64], bool]] | None = None,
    plan: NDArray[np.float64] | None = None,
    view: tuple[float, float, float] | None = None,
) -> None:
    """One frame into `ax`: lanes (the ego's route shaded), vehicles (ego red, tracked blue), every
    mode of each tracked agent over the next 5 s as opaque as its probability, the most likely one
    labelled with it, and the ego's plan (x, y, ... per step; dashed red) if given; centred on the
    ego (`VIEW_M`) unless `view` (x, y, half-width) says where."""
    for left, right, on_route in lanes if lanes is not None else lane_outlines(env):
        outline = np.vstack([left, right[::-1]])
        ax.add_patch(Polygon(outline, closed=True, fc="#dfe8f1" if on_route else "#eeeeee", ec="#b0b0b0", lw=0.5))
    tracked = set(pred.ids.tolist()) if pred is not None else set()
    for i, (pose, size, agent_id) in enumerate(
        zip(scene.agents.pose, scene.agents.size, scene.agents.ids, strict=True)
    ):
        colour = "#d62728" if i == 0 else ("#1f77b4" if int(agent_id) in tracked else "#8c8c8c")
        ax.add_patch(Polygon(box(pose, size), closed=True, fc=colour, ec="black", lw=0.5, zorder=3))
    if pred is not None:
        best = pred.probs.argmax(axis=1)
        for a in range(len(pred.ids)):
            for m, p in enumerate(pred.probs[a]):
                traj = pred.traj[a, m, :SHOWN_STEPS]
                alpha = float(np.clip(p, MIN_OPACITY, 1.0))
                lw = 1.8 if m == best[a] else 1.0
                ax.plot(traj[:, 0], traj[:, 1], color="#1f77b4", lw=lw, alpha=alpha, zorder=4)
            traj = pred.traj[a, best[a], :SHOWN_STEPS]
            tx, ty = traj[min(10, len(traj) - 1)]  # 1 s ahead: inside the view more often than the end
            ax.text(
                tx,
                ty,
                f"{pred.probs[a, best[a]]:.2f}",
                fontsize=6,
                color="#08306b",
                zorder=5,
                clip_on=True,
            )
    if plan is not None:
        ax.plot(plan[:, 0], plan[:, 1], color="#d62728", lw=1.5, ls="--", zorder=4)
    x, y, half = view if view is not None else (*scene.agents.pose[0, :2], VIEW_M)
    ax.set_xlim(x - half, x + half)
    ax.set_ylim(y + half, y - half)  # highway-env's y axis points down the screen
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=8)


class EpisodeRecorder:
    """Writes one PNG per step of an episode into a folder, then the episode as a GIF.

    Pass `recorder.on_step` to `run_episode`; call `close()` at the end.
    """

    def __init__(self, folder: Path, label: str) -> None:
        self.folder, self.label = folder, label
        self.folder.mkdir(parents=True, exist_ok=True)
        self.frames: list[Path] = []
        self._lanes: Any = None
        self._fig, self._ax = plt.subplots(figsize=(5, 5))

    def on_step(self, env: DrivingEnv, info: dict[str, Any]) -> None:
        scene: Scene = info["scene"]
        if self._lanes is None:
            self._lanes = lane_outlines(env)
        self._ax.clear()
        title = f"{self.label}  t = {scene.step / 10:.1f} s"
        draw_scene(self._ax, env, scene, info.get("prediction"), title, self._lanes)
        path = self.folder / f"frame_{scene.step:04d}.png"
        self._fig.savefig(path, dpi=80)
        self.frames.append(path)

    def close(self) -> Path | None:
        """The GIF of the frames (10 frames per second, the simulation rate)."""
        plt.close(self._fig)
        if not self.frames:
            return None
        images = [Image.open(p).convert("P", palette=Image.Palette.ADAPTIVE) for p in self.frames]
        gif = self.folder.with_suffix(".gif")
        images[0].save(gif, save_all=True, append_images=images[1:], duration=100, loop=0)
        return gif
