"""Sum tree and min tree for proportional prioritised replay (Schaul et al. 2016).

Both trees live in one float64 array each, laid out as a binary heap over a power-of-two number of
leaves: node 1 is the root, node k has children 2k and 2k+1, and leaf i is node `capacity + i`.
Every operation works on a whole batch of indices at once and walks the tree level by level, so a
batch of B costs O(B log N) numpy work and no Python loop per sample.
"""

import numpy as np


class SumTree:
    """Priorities p_i with O(log N) batched retrieval by prefix sum, and their minimum."""

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"SumTree size must be >= 1, got {size}")
        self.size = size  # number of usable leaves
        self.capacity = 1 << (size - 1).bit_length()  # leaves, rounded up to a power of two
        self.depth = self.capacity.bit_length() - 1  # levels below the root
        self.sums = np.zeros(2 * self.capacity, dtype=np.float64)  # empty leaves weigh 0
        self.mins = np.full(2 * self.capacity, np.inf, dtype=np.float64)  # ... and never the minimum

    @property
    def total(self) -> float:
        return float(self.sums[1])

    @property
    def min(self) -> float:
        return float(self.mins[1])

    def _check(self, indices: np.ndarray) -> None:
        if indices.size and (indices.min() < 0 or indices.max() >= self.size):
            bad = indices[(indices < 0) | (indices >= self.size)]
            raise IndexError(f"sum-tree indices must lie in [0, {self.size}), got {bad[:3].tolist()}")

    def __getitem__(self, indices) -> np.ndarray:
        indices = np.asarray(indices, dtype=np.int64)
        self._check(indices)
        return self.sums[self.capacity + indices]

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set p[indices] = priorities and repair every ancestor.

        A batch may name the same index twice (a transition sampled twice); the last value wins, as
        it would in a loop. Parents are recomputed from their children rather than shifted by a
        difference, so a parent named twice is just written twice with the same value and no change
        is ever added twice.
        """
        indices = np.asarray(indices, dtype=np.int64)
        priorities = np.asarray(priorities, dtype=np.float64)
        if indices.size == 0:
            return
        self._check(indices)  # a negative index would write an inner node, one >= size an unused leaf
        if priorities.shape != indices.shape:
            raise ValueError(f"{indices.size} indices but {priorities.size} priorities")
        # keep the last occurrence of each index (np.unique on the reversed array finds it first)
        unique, first_in_reversed = np.unique(indices[::-1], return_index=True)
        nodes = unique + self.capacity
        values = priorities[::-1][first_in_reversed]
        self.sums[nodes] = values
        self.mins[nodes] = np.where(values > 0, values, np.inf)  # a zero priority is an empty leaf
        for _ in range(self.depth):
            nodes = nodes >> 1
            left, right = 2 * nodes, 2 * nodes + 1
            self.sums[nodes] = self.sums[left] + self.sums[right]
            self.mins[nodes] = np.minimum(self.mins[left], self.mins[right])

    def find(self, prefix_sums: np.ndarray) -> np.ndarray:
        """For each u in prefix_sums (0 <= u < total), the leaf i with sum(p[:i]) <= u < sum(p[:i+1]).

        All queries descend together, one level per step. A query only turns right into a subtree
        that holds mass, so rounding can never land it on an empty (zero-priority) leaf.
        """
        u = np.asarray(prefix_sums, dtype=np.float64).copy()
        nodes = np.ones(u.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * nodes
            left_sum = self.sums[left]
            go_right = (u >= left_sum) & (self.sums[left + 1] > 0)
            u -= np.where(go_right, left_sum, 0.0)
            nodes = left + go_right
        return nodes - self.capacity
