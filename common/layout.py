"""The contracts between the simulator side and the networks: the macro-action set (the Q head's
outputs) and the observation's feature layout (what the encoder reads)."""

from __future__ import annotations

import numpy as np

OPTIONS = np.array(
    [(-4, 0), (-2, -1), (-2, 0), (-2, 1), (0, -1), (0, 0), (0, 1), (1, -1), (1, 0), (1, 1), (3, 0)],
    dtype=np.float64,
)
"""The paper's 11 macro-actions: (acceleration m/s^2, lateral speed m/s); a in {-4, -2, 0, 1, 3},
v_l in {-1, 0, 1} only for a in {-2, 0, 1}."""
NUM_OPTIONS = len(OPTIONS)

AGENT_FEATURES = ("x", "y", "cos_h", "sin_h", "vx", "vy", "length", "width")
MAP_FEATURES = ("x", "y", "cos_h", "sin_h", "on_route", "speed_limit")
