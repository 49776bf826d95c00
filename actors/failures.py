"""Why an episode failed, by class: what the planner must fix is read from these counts.

A collision is classified from the last second before contact, in the Frenet frame of the ego's
route (so a curved road reads like a straight one):
- `crossing`: the other's heading differs from the ego's by more than 45 degrees (a junction).
- Otherwise, if the two already overlapped laterally a second before contact, the contact is
  end-on: `rear_end` (the ego ran into a vehicle ahead) or `follower` (a vehicle behind ran into
  the ego).
- Otherwise a lateral move closed the gap: `cut_in` (the other moved more towards the ego) or
  `ego_lateral` (the ego moved more towards the other).
Leaving the road is `offroad_lane_end` where the ego has just passed the end of a lane that has
no continuation, `offroad` elsewhere. A time-out is `timeout_blocked` where the ego stood still
(mean speed under 0.5 m/s) for its last 3 s, `timeout_slow` otherwise. `unclassified`: a
collision where no crashed vehicle or object is left on the road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath, wrap_angle

F = NDArray[np.float64]
CLASSES = (
    "rear_end",
    "follower",
    "cut_in",
    "ego_lateral",
    "crossing",
    "offroad_lane_end",
    "offroad",
    "timeout_blocked",
    "timeout_slow",
    "unclassified",
)
LOOKBACK_STEPS = 10
CROSSING_RAD = np.pi / 4
BLOCKED_STEPS = 30
BLOCKED_SPEED = 0.5


@dataclass(frozen=True)
class Failure:
    kind: str
    """One of `CLASSES`."""
    other: int | None = None
    """The id of the vehicle the ego collided with."""
    other_influenced: bool | None = None
    """Whether that vehicle's decisions had read the ego (`actors.traffic`)."""


def collision_class(path: ReferencePath, ego: F, other: F, widths: tuple[float, float]) -> str:
    """The class of a collision from the ego's and the other's poses (T, 3) over the steps up to
    contact (the last row), and the two vehicles' widths."""
    if abs(float(wrap_angle(np.asarray(other[-1, 2] - ego[-1, 2])))) > CROSSING_RAD:
        return "crossing"
    back = max(0, len(ego) - 1 - LOOKBACK_STEPS)
    s, l = path.project(np.stack([ego[[back, -1], :2], other[[back, -1], :2]]))  # (2 vehicles, 2 times)
    side_gap = 0.5 * (widths[0] + widths[1])
    if abs(l[1, 0] - l[0, 0]) < side_gap:
        return "rear_end" if s[1, -1] > s[0, -1] else "follower"
    towards = np.sign(l[1, 0] - l[0, 0])  # from the ego to the other, a second before
    ego_move = (l[0, 1] - l[0, 0]) * towards
    other_move = -(l[1, 1] - l[1, 0]) * towards
    return "cut_in" if other_move > ego_move else "ego_lateral"


def timeout_class(speeds: F) -> str:
    """`timeout_blocked` if the ego stood still over its last `BLOCKED_STEPS` steps."""
    return "timeout_blocked" if float(np.mean(speeds[-BLOCKED_STEPS:])) < BLOCKED_SPEED else "timeout_slow"


def count(kinds: list[str | None]) -> dict[str, int]:
    """Failure classes (None for a success) counted, in `CLASSES` order, those that did not occur
    left out."""
    return {k: kinds.count(k) for k in CLASSES if k in kinds}
