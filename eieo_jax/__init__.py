"""eieo-jax: Ease-In-Ease-Out fine-tuning and its baselines as one jitted, vmapped PPO."""

from eieo_jax import curriculum
from eieo_jax.curriculum import Curriculum, StageRule
from eieo_jax.loop import CurriculumTrainer, Run, TrainOutput, TrainState, UpdateRecord, make_train
from eieo_jax.methods import METHODS, Method, get_method, make_run, stack_runs
from eieo_jax.networks import NetworkConfig, make_network
from eieo_jax.ppo import Hyperparams, PPOConfig, PPOState, Trainer, make_ppo
from eieo_jax.transfers import TransferResult, transfer

__all__ = [
    "METHODS", "Curriculum", "CurriculumTrainer", "Hyperparams", "StageRule", "Method", "NetworkConfig", "PPOConfig",
    "PPOState", "Run", "TrainOutput", "TrainState", "Trainer", "UpdateRecord", "get_method", "make_network",
    "make_ppo", "make_run", "make_train", "curriculum", "stack_runs", "TransferResult", "transfer",
]
