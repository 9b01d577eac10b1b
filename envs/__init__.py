"""Pure-functional environments with traced task parameters (see :mod:`envs.core` for the contract)."""

from envs.core import (
    LEFT,
    NOT_REACHED,
    RIGHT,
    THROUGH,
    AutoReset,
    Environment,
    EpisodeSummary,
    State,
    StepMetrics,
    Trajectory,
    batch_reset,
    rollout,
    run_episode,
)
from envs.navigation import Navigation1, NavParams
from envs.navigation2 import Nav2Params, Navigation2
from envs.toy import ToyNavigation

REGISTRY = {"nav1": Navigation1, "nav2": Navigation2, "toy": ToyNavigation}


def make(name: str, **kwargs) -> Environment:
    """Build a registered environment by name (``"nav1"``) with static options as keyword arguments."""
    if name not in REGISTRY:
        raise ValueError(f"unknown environment {name!r}; known: {sorted(REGISTRY)}")
    return REGISTRY[name](**kwargs)


__all__ = [
    "LEFT", "NOT_REACHED", "RIGHT", "THROUGH", "AutoReset", "Environment", "EpisodeSummary", "NavParams",
    "Nav2Params", "Navigation1", "Navigation2", "State", "ToyNavigation", "StepMetrics", "Trajectory", "batch_reset", "make", "rollout", "run_episode",
    "REGISTRY",
]
