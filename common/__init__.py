"""What the four MaPER scripts share: the sum tree, the replay buffer on it, the dynamic loss weights."""

from common.buffer import Batch, ReplayBuffer, importance_weights
from common.loss_weights import DynamicLossWeights
from common.sum_tree import SumTree

__all__ = ["Batch", "DynamicLossWeights", "ReplayBuffer", "SumTree", "importance_weights"]
