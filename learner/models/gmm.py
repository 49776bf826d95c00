"""A prediction as every predictor decodes it: M Gaussian modes per agent with their scores."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class GMMOutput:
    mean: Tensor  # (..., M, T_f, 2) positions in the agent's frame
    sigma: Tensor  # (..., M, T_f, 2)
    logits: Tensor  # (..., M) mode scores; softmax gives probabilities

    @property
    def probs(self) -> Tensor:
        return torch.softmax(self.logits, dim=-1)
