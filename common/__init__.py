"""What the four MaPER scripts share: the sum tree, the replay buffer on it, the dynamic loss weights,
checkpoints that resume a run and the lifecycle around each training loop, the continuous-control scripts'
evaluation, and the paper's env variants (registered on import)."""

from common import checkpoint, envs
from common.buffer import Batch, InvalidPriorities, ReplayBuffer, importance_weights
from common.loss_weights import DynamicLossWeights
from common.sum_tree import SumTree

__all__ = ["Batch", "DynamicLossWeights", "InvalidPriorities", "ReplayBuffer", "SumTree", "checkpoint", "envs",
           "importance_weights"]
