"""What the four MaPER scripts share, in two layers.

The algorithm (these import only each other, numpy and torch; copy them alone into other code):
  sum_tree.py      the sum tree of priorities
  buffer.py        the replay buffer on it: uniform or proportional sampling, importance weights (Eqs. 7-9)
  loss_weights.py  the dynamic loss weights xi of MaPER's Eq. (5) (magnitude scales and DWA)
  networks.py      mlp, the network every script builds on
  lfiw.py          the LfIW sampler (Fig. 4(a)), a variant
  shaping.py       the CE/IE reward shaping of the sparse tasks (Table 2), a variant

The run (these may import the algorithm's files, never the other way round):
  checkpoint.py    checkpoints and resume, the lifecycle around each training loop, the run's one-line faults
  logs.py          the update window's statistics, summed on the device, read and written once a window
  evaluation.py    the continuous-control scripts' evaluation
  envs.py          env checks and the paper's env variants (registered on import)
"""

from common.buffer import Batch, Diverged, InvalidPriorities, ReplayBuffer, importance_weights
from common.loss_weights import DynamicLossWeights
from common.sum_tree import SumTree

__all__ = ["Batch", "Diverged", "DynamicLossWeights", "InvalidPriorities", "ReplayBuffer", "SumTree",
           "importance_weights"]
