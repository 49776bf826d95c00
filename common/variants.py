"""The method's variants (the paper's Table I rows and Fig. 4 baselines), selectable by name."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from common.config import ConfigError


@dataclass(frozen=True)
class Variant:
    name: str
    row: str
    """The paper's name for it."""
    search: bool
    """MCTS plans (else: greedy on Q, the DQN agent)."""
    prior: Literal["uniform", "q", "il"]
    belief: Literal["offline", "online", "online_ego"]
    """offline: decode z_t; online: belief update f_rho without / with the ego's plan."""
    train_q: bool
    train_belief: bool


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("dqn", "DQN Agent", False, "uniform", "offline", True, False),
        Variant("mcts-offline", "MCTS + Offline model", True, "uniform", "offline", False, False),
        Variant("mcts-il-offline", "MCTS + IL + Offline model", True, "il", "offline", False, False),
        Variant("mcts-online", "MCTS + Online update", True, "uniform", "online", False, True),
        Variant("mcts-il-online", "MCTS + IL + Online update", True, "il", "online", False, True),
        Variant("mcts-dqn-offline", "MCTS + DQN + Offline model", True, "q", "offline", True, False),
        Variant("mcts-dqn-online", "MCTS + DQN + Online update", True, "q", "online", True, True),
        Variant("mcts-dqn-online-ego", "MCTS + DQN + Online update (w/ ego)", True, "q", "online_ego", True, True),
    )
}


def refuse_overridden(variant: Variant, overrides: list[str] | tuple[str, ...]) -> None:
    """A `--set planner.prior=...` the variant would override is an error naming the variant's
    value, not a setting ignored without a word."""
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "planner.prior" and value.strip() != variant.prior:
            raise ConfigError(
                f"--set {item.strip()}: the variant {variant.name} plans with planner.prior={variant.prior}; "
                "drop the --set, or pick the variant with that prior"
            )


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise ConfigError(f"unknown variant '{name}' (known: {', '.join(VARIANTS)})")
    return VARIANTS[name]
