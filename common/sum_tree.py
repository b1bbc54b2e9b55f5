"""Sum tree and min tree for proportional prioritised replay (Schaul et al. 2016).

Both trees live in one float64 array each, laid out as a binary heap over a power-of-two number of
leaves: node 1 is the root, node k has children 2k and 2k+1, level j holds nodes [2^j, 2^(j+1)), and
leaf i is node `capacity + i`. Every operation works on a whole batch of indices at once, with no
Python loop per sample:

- the top `dense_levels` levels (1023 nodes by default) are small and contiguous: a query enters the
  tree at their bottom level through one cumulative sum and a binary search, and an update rebuilds
  the levels above that whole, one strided add per level. Below, the levels are walked node by node,
  one vectorised step per level (a batch of B costs O(B log N) numpy work). Near the root a batch of
  a few hundred touches most nodes anyway, and each node-by-node step costs a fixed few microseconds
  of gathers and scatters; the contiguous work costs less.
- a single index (one new transition) rewrites its leaf-to-root path in a handful of numpy calls:
  each ancestor's sum is a running sum of the leaf and the siblings on the path.

All three give the same node values bit for bit (a parent is always left + right, and IEEE addition
is commutative), so they can be mixed freely.
"""

import numpy as np


class SumTree:
    """Priorities p_i with O(log N) batched retrieval by prefix sum, and their minimum."""

    def __init__(self, size: int, dense_levels: int = 10):
        if size < 1:
            raise ValueError(f"SumTree size must be >= 1, got {size}")
        self.size = size  # number of usable leaves
        self.capacity = 1 << (size - 1).bit_length()  # leaves, rounded up to a power of two
        self.depth = self.capacity.bit_length() - 1  # levels below the root
        self.dense_levels = min(max(dense_levels, 1), self.depth + 1)  # the root's level is always dense
        self.sums = np.zeros(2 * self.capacity, dtype=np.float64)  # empty leaves weigh 0
        self.mins = np.full(2 * self.capacity, np.inf, dtype=np.float64)  # ... and never the minimum
        self._below, self._above = np.arange(self.depth), np.arange(1, self.depth + 1)  # node >> k: k levels up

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

    def leaves(self, n: int) -> np.ndarray:
        """A copy of the first n leaves (a buffer's filled slots): all a checkpoint needs, since every other node is
        a sum or a minimum of them and the leaves past n are empty."""
        return self.sums[self.capacity:self.capacity + n].copy()

    def load_leaves(self, leaves: np.ndarray) -> None:
        """Rebuild the tree from its first leaves (what `leaves` gave), the others empty: node for node, bit for bit,
        the tree they came from (a parent is always left + right)."""
        self.sums[:], self.mins[:] = 0.0, np.inf
        if len(leaves):
            self.update(np.arange(len(leaves)), np.asarray(leaves, dtype=np.float64))

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set p[indices] = priorities and repair every ancestor.

        A batch may name the same index twice (a transition sampled twice); the last value wins, as
        it would in a loop. Parents are recomputed from their children rather than shifted by a
        difference, so a parent named twice is just written twice with the same value and no change
        is ever added twice.
        """
        indices = np.asarray(indices, dtype=np.int64)
        priorities = np.asarray(priorities, dtype=np.float64)
        if priorities.shape != indices.shape:
            raise ValueError(f"{indices.size} indices but {priorities.size} priorities")
        sums, mins = self.sums, self.mins
        if indices.size == 1 and self.depth > 0:  # one leaf (a new transition): its whole path at once
            index, value = indices.item(), priorities.item()
            if not 0 <= index < self.size:
                self._check(indices)
            leaf = index + self.capacity
            siblings, parents = (leaf >> self._below) ^ 1, leaf >> self._above  # the path's, and its parents
            sums[leaf], mins[leaf] = value, value if value > 0 else np.inf  # a zero priority is an empty leaf
            running = sums[siblings]
            running[0] += sums[leaf]  # then ((leaf + sibling_0) + sibling_1) + ...: what a rebuild adds
            sums[parents] = np.cumsum(running)
            mins[parents] = np.minimum.accumulate(np.minimum(mins[siblings], mins[leaf]))
            return
        if indices.size == 0:
            return
        self._check(indices)  # a negative index would write an inner node, one >= size an unused leaf
        # keep the last occurrence of each index (np.unique on the reversed array finds it first)
        unique, first_in_reversed = np.unique(indices[::-1], return_index=True)
        nodes = unique + self.capacity
        values = priorities[::-1][first_in_reversed]
        sums[nodes] = values
        mins[nodes] = np.where(values > 0, values, np.inf)
        sparse = self.depth + 1 - self.dense_levels  # levels above the leaves walked node by node, bottom up
        parents = nodes >> self._above[:sparse, None]  # all of their nodes at once, one row a level
        lefts = parents << 1
        for nodes, left, right in zip(parents, lefts, lefts + 1):
            sums[nodes] = sums[left] + sums[right]
            mins[nodes] = np.minimum(mins[left], mins[right])
        for level in range(self.dense_levels - 2, -1, -1):  # the dense levels, whole, bottom up
            start, children = 1 << level, slice(2 << level, 4 << level)
            np.add(sums[children][::2], sums[children][1::2], out=sums[start : 2 * start])
            np.minimum(mins[children][::2], mins[children][1::2], out=mins[start : 2 * start])

    def find(self, prefix_sums: np.ndarray) -> np.ndarray:
        """For each u in prefix_sums (0 <= u < total), the leaf i with sum(p[:i]) <= u < sum(p[:i+1]).

        A query only ever enters a node that holds mass, so rounding can never land it on an empty
        (zero-priority) leaf.
        """
        if not self.sums[1] > 0:
            raise ValueError("cannot search a sum tree that holds no mass")
        u = np.asarray(prefix_sums, dtype=np.float64).copy()
        # the bottom dense level at once: the first node whose running sum exceeds u
        first = 1 << (self.dense_levels - 1)
        level = self.sums[first : 2 * first]
        before = np.zeros(first + 1)
        np.cumsum(level, out=before[1:])
        k = np.searchsorted(before[1:], u, side="right")
        # u >= the cumulative sum's rounded total: the last node that holds mass
        k = np.minimum(k, np.flatnonzero(level)[-1])
        u -= before[k]
        nodes = first + k
        for _ in range(self.depth + 1 - self.dense_levels):  # then down the sparse levels together
            left = 2 * nodes
            left_sum = self.sums[left]
            go_right = (u >= left_sum) & (self.sums[left + 1] > 0)
            u -= np.where(go_right, left_sum, 0.0)
            nodes = left + go_right
        return nodes - self.capacity
