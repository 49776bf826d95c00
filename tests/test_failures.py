"""The failure taxonomy: one constructed case per class, on a straight and on a curved route."""

from __future__ import annotations

import numpy as np
import pytest

from actors.failures import CLASSES, collision_class, count, timeout_class
from actors.geometry import ReferencePath

STRAIGHT = ReferencePath(np.array([[0.0, 0.0], [500.0, 0.0]]))
# a quarter circle of radius 100 m: the classes are read in the route's frame, not the world's
ARC = ReferencePath(
    np.stack([100 * np.sin(np.linspace(0, np.pi / 2, 200)), 100 - 100 * np.cos(np.linspace(0, np.pi / 2, 200))], 1)
)
WIDTHS = (2.0, 2.0)


def track(path: ReferencePath, s: np.ndarray, l: np.ndarray, dheading: float = 0.0) -> np.ndarray:
    """Poses (T, 3) of a vehicle at Frenet (s, l) of `path`, heading along it plus `dheading`."""
    return np.column_stack([path.position(s, l), path.heading(s) + dheading])


T = np.arange(11) * 0.1  # the last second before contact
CASES = {
    # the ego at 15 m/s closes on a slow vehicle ahead in its lane
    "rear_end": ((100 + 15 * T, 0 * T), (115 + 5 * T, 0 * T)),
    # a fast vehicle behind closes on the ego
    "follower": ((100 + 5 * T, 0 * T), (90 + 15 * T - 5.0, 0 * T)),
    # the other moves from the next lane into the ego's, beside it
    "cut_in": ((100 + 10 * T, 0 * T), (101 + 10 * T, 3.5 - 1.6 * T)),
    # the ego moves into a vehicle driving straight in the next lane
    "ego_lateral": ((100 + 10 * T, 1.6 * T), (101 + 10 * T, 3.5 + 0 * T)),
}


@pytest.mark.parametrize("path", [STRAIGHT, ARC], ids=["straight", "curved"])
@pytest.mark.parametrize("kind", list(CASES))
def test_each_collision_class_is_recognised(path: ReferencePath, kind: str) -> None:
    (es, el), (os_, ol) = CASES[kind]
    assert collision_class(path, track(path, es, el), track(path, os_, ol), WIDTHS) == kind


def test_a_vehicle_across_the_egos_heading_is_a_crossing_conflict() -> None:
    ego = track(STRAIGHT, 100 + 8 * T, 0 * T)
    other = track(STRAIGHT, 104 + 0 * T, -6 + 6 * T, dheading=np.pi / 2)
    assert collision_class(STRAIGHT, ego, other, WIDTHS) == "crossing"


def test_a_time_out_is_blocked_only_when_the_ego_stood_still() -> None:
    assert timeout_class(np.r_[np.full(50, 8.0), np.full(30, 0.1)]) == "timeout_blocked"
    assert timeout_class(np.full(80, 2.0)) == "timeout_slow"


def test_counts_follow_the_class_order_and_skip_successes() -> None:
    found = count(["follower", None, "rear_end", "follower"])
    assert list(found) == ["rear_end", "follower"] and found == {"rear_end": 1, "follower": 2}
    assert set(found) <= set(CLASSES)
