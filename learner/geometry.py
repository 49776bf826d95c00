"""Planar frame changes on torch tensors, as `actors.geometry` has them on numpy arrays: a pose is
(x, y, heading); every function broadcasts over leading dimensions."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def wrap_angle(a: Tensor) -> Tensor:
    """Angles mapped to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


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
    return rotate(points, origin[..., 2]) + origin[..., :2]
