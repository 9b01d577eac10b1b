"""eieo-jax: Ease-In-Ease-Out fine-tuning and its baselines as one jitted, vmapped PPO."""

from eieo_jax import curriculum
from eieo_jax.curriculum import Curriculum, StageRule
from eieo_jax.inference import (ActionSaturation, PolicyScore, Rollout, evaluate, make_inference_fn, rollout,
                                saturation, saturation_warning)
from eieo_jax.loop import CurriculumTrainer, Run, TrainOutput, TrainState, UpdateRecord, make_train
from eieo_jax.methods import METHODS, Method, get_method, make_run, program_of, stack_runs
from eieo_jax.networks import NetworkConfig, make_network
from eieo_jax.ppo import MAJORITY, Hyperparams, PPOConfig, PPOState, Trainer, make_ppo
from eieo_jax.progress import train_batch, use_compilation_cache
from eieo_jax.sources import SourceResult, SourceRule, train_source
from eieo_jax.tracking import TensorBoardTracker, Tracker
from eieo_jax.transfers import TransferResult, transfer

__all__ = [
    "MAJORITY", "METHODS", "ActionSaturation", "Curriculum", "CurriculumTrainer", "Hyperparams", "StageRule",
    "Method", "NetworkConfig", "PPOConfig", "PPOState", "PolicyScore", "Rollout", "Run", "SourceResult",
    "SourceRule", "TensorBoardTracker", "Tracker", "TrainOutput", "TrainState", "Trainer", "TransferResult",
    "UpdateRecord", "curriculum", "evaluate", "get_method", "make_inference_fn", "make_network", "make_ppo",
    "make_run", "make_train", "program_of", "rollout", "saturation", "saturation_warning", "stack_runs", "train_batch",
    "train_source", "transfer", "use_compilation_cache",
]
