"""Macro-action MCTS over predicted beliefs (the paper's Sec. III-C)."""
