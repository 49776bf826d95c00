from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from actors.geometry import ReferencePath, relative_poses, to_global, to_local, wrap_angle

finite = st.floats(-500, 500, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)


@given(st.lists(st.tuples(finite, finite), min_size=1, max_size=20), finite, finite, angle)
def test_local_global_round_trip(pts: list[tuple[float, float]], ox: float, oy: float, oh: float) -> None:
    p = np.array(pts)
    origin = np.array([ox, oy, oh])
    np.testing.assert_allclose(to_global(to_local(p, origin), origin), p, atol=1e-8)
    np.testing.assert_allclose(
        np.linalg.norm(to_local(p, origin), axis=-1), np.linalg.norm(p - origin[:2], axis=-1), atol=1e-8
    )


def test_local_frame_axes() -> None:
    origin = np.array([10.0, 5.0, np.pi / 2])  # facing +y
    np.testing.assert_allclose(to_local(np.array([10.0, 8.0]), origin), [3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(to_local(np.array([7.0, 5.0]), origin), [0.0, 3.0], atol=1e-12)  # left is +y


def test_relative_poses_antisymmetric() -> None:
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-50, 50, (6, 2)), rng.uniform(-np.pi, np.pi, 6)]
    rel = relative_poses(poses)
    assert rel.shape == (6, 6, 3)
    np.testing.assert_allclose(rel[np.arange(6), np.arange(6)], 0.0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(rel[..., 2] + rel[..., 2].T), 0.0, atol=1e-12)
    # j seen from i, then mapped back to the world with i's pose, is j
    for i in range(6):
        np.testing.assert_allclose(to_global(rel[i, :, :2], poses[i]), poses[:, :2], atol=1e-9)


def _curve() -> ReferencePath:
    t = np.linspace(0, np.pi, 200)
    return ReferencePath(np.c_[30 * np.cos(t), 30 * np.sin(t)])


@settings(max_examples=60)
@given(st.floats(0.0, 90.0), st.floats(-3.0, 3.0))
def test_frenet_round_trip(s: float, l: float) -> None:
    path = _curve()
    xy = path.position(s, l)
    s2, l2 = path.project(xy)
    # the projection is a true foot point, so it maps back to the same place ...
    np.testing.assert_allclose(path.position(s2, l2), xy, atol=1e-6)
    # ... and differs from (s, l) only inside a corner, by at most |l| times the turn at a vertex
    turn = np.abs(wrap_angle(np.diff(path.seg_heading))).max()
    assert abs(s2 - s) <= abs(l) * turn + 1e-6
    assert abs(l2 - l) <= abs(l) * turn + 1e-6


def test_frenet_left_is_positive_and_extends_past_the_end() -> None:
    path = ReferencePath(np.array([[0.0, 0.0], [10.0, 0.0]]))
    np.testing.assert_allclose(path.position(5.0, 2.0), [5.0, 2.0])
    np.testing.assert_allclose(path.position(15.0, 0.0), [15.0, 0.0])
    s, l = path.project(np.array([[20.0, -1.0], [-3.0, 0.5]]))
    np.testing.assert_allclose(s, [20.0, -3.0])
    np.testing.assert_allclose(l, [-1.0, 0.5])


def test_the_torch_frame_changes_are_the_numpy_ones() -> None:
    import torch

    from actors.geometry import rotate as rotate_np
    from actors.geometry import to_global as to_global_np
    from actors.geometry import to_local as to_local_np
    from actors.geometry import wrap_angle as wrap_np
    from learner import geometry as tg

    rng = np.random.default_rng(0)
    points, origin = rng.normal(0, 20, (5, 7, 2)), np.c_[rng.normal(0, 20, (5, 2)), rng.uniform(-7, 7, 5)][:, None]
    angles = rng.uniform(-20, 20, 50)
    tp, to = torch.from_numpy(points), torch.from_numpy(origin)
    np.testing.assert_allclose(tg.to_local(tp, to).numpy(), to_local_np(points, origin), atol=1e-9)
    np.testing.assert_allclose(tg.to_global(tg.to_local(tp, to), to).numpy(), points, atol=1e-9)
    np.testing.assert_allclose(tg.to_global(tp, to).numpy(), to_global_np(points, origin), atol=1e-9)
    np.testing.assert_allclose(tg.rotate(tp, to[..., 2]).numpy(), rotate_np(points, origin[..., 2]), atol=1e-9)
    wrapped = tg.wrap_angle(torch.from_numpy(angles)).numpy()
    assert np.all(np.abs(wrapped) <= np.pi)
    np.testing.assert_allclose(np.cos(wrapped - wrap_np(angles)), 1.0, atol=1e-12)  # the same angle, mod 2 pi
