"""Pure-functional environments with traced task parameters (see :mod:`envs.core` for the contract)."""

from envs.core import (
    LEFT,
    NOT_REACHED,
    RIGHT,
    THROUGH,
    AutoReset,
    BarrierOracles,
    MDP,
    Wrapper,
    Environment,
    EpisodeSummary,
    State,
    StepMetrics,
    Trajectory,
    batch_reset,
    rollout,
    run_episode,
)
from envs import regions
from envs.adapters import AdaptedParams, from_brax, from_gymnax
from envs.navigation import Navigation1, NavParams
from envs.navigation2 import Nav2Params, Navigation2
from envs.spaces import Box, Discrete
from envs.toy import ToyNavigation

#: name -> "module:class"; MJX envs are imported on first use, so ``import envs`` does not load MuJoCo
REGISTRY = {"nav1": "envs.navigation:Navigation1", "nav2": "envs.navigation2:Navigation2",
            "toy": "envs.toy:ToyNavigation", "lunar": "envs.lunar:LunarLander",
            "ant": "envs.ant:Ant", "fetch": "envs.fetch:FetchReach",
            "feeding": "envs.feeding:Feeding"}
_LAZY = {"LunarLander": "envs.lunar", "LanderParams": "envs.lunar", "Ant": "envs.ant", "AntParams": "envs.ant",
         "FetchReach": "envs.fetch", "FetchParams": "envs.fetch",
         "Feeding": "envs.feeding", "FeedingParams": "envs.feeding"}


def env_class(name: str) -> type:
    """The class registered as ``name``."""
    if name not in REGISTRY:
        raise ValueError(f"unknown environment {name!r}; known: {sorted(REGISTRY)}")
    import importlib

    module, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make(name: str, **kwargs) -> Environment:
    """Build a registered environment by name (``"nav1"``) with static options as keyword arguments."""
    return env_class(name)(**kwargs)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'envs' has no attribute {name!r}")


__all__ = [
    "AdaptedParams", "from_brax", "from_gymnax", "regions",
    "LEFT", "NOT_REACHED", "RIGHT", "THROUGH", "Ant", "AntParams", "AutoReset", "BarrierOracles", "Box", "Discrete",
    "Environment", "EpisodeSummary", "MDP", "Wrapper", "Feeding", "FeedingParams", "FetchParams", "FetchReach",
    "LanderParams", "LunarLander", "NavParams", "env_class", "Nav2Params", "Navigation1", "Navigation2", "State",
    "ToyNavigation", "StepMetrics", "Trajectory", "batch_reset", "make", "rollout", "run_episode", "REGISTRY",
]
