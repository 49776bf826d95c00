"""Planar frame changes on torch tensors, as `actors.geometry` has them on numpy arrays: a pose is
(x, y, heading); every function broadcasts over leading dimensions."""

from __future__ import annotations

import torch
from torch import Tensor


def wrap_angle(a: Tensor) -> Tensor:
    """Angles mapped to [-pi, pi]."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def rotate(points: Tensor, angle: Tensor) -> Tensor:
    """Points (..., 2) rotated by `angle` (...) about the origin."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], -1)


def to_local(points: Tensor, origin: Tensor) -> Tensor:
    """World points (..., 2) in the frames of origin poses (..., 3)."""
    return rotate(points - origin[..., :2], -origin[..., 2])


def to_global(points: Tensor, origin: Tensor) -> Tensor:
    """Inverse of `to_local`."""
    c, s = torch.cos(origin[..., 2]), torch.sin(origin[..., 2])
    x, y = points[..., 0], points[..., 1]
    # the origin first: the order the actors' predictions were computed in, so they stay bit-equal
    return torch.stack([origin[..., 0] + c * x - s * y, origin[..., 1] + s * x + c * y], -1)
