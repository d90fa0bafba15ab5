"""Training: data windows, objectives (vanilla, streaming), train state + EMA, loop, checkpoints."""

from sjax.train.checkpoint import CheckpointError, Restored, restore_for_eval
from sjax.train.data import Norm, WindowSampler, load_data
from sjax.train.losses import streaming_loss, vanilla_loss
from sjax.train.loop import RunConfig, run_training
from sjax.train.state import TrainConfig, TrainState

__all__ = ["CheckpointError", "Norm", "Restored", "RunConfig", "TrainConfig", "TrainState",
           "WindowSampler", "load_data", "restore_for_eval", "run_training", "streaming_loss",
           "vanilla_loss"]
