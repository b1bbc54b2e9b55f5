"""Replay buffer with uniform or proportional prioritised sampling (Schaul et al. 2016; MaPER Eqs. 7-9).

Transitions are kept on the training device in a circular float32 array, one row per transition,
[s | a | r | s' | terminated]; `obs`, `actions`, `rewards`, `next_obs` and `terminations` are views of
its columns, and a sampled batch's fields are views of the gathered rows. With `prioritized=True` a
`SumTree` holds p_i = (sigma_i + eps)^alpha for every stored transition; the caller computes sigma
(|TD error| for PER, Eq. (10) for MaPER) and hands it back through `update_priorities` after each
gradient step.
"""

from typing import NamedTuple

import numpy as np
import torch

from common.sum_tree import SumTree

IS_WEIGHT_NORMS = ("buffer", "batch")


def importance_weights(priorities: np.ndarray, min_priority: float, beta: float, norm: str) -> np.ndarray:
    """Eq. (9): w_i = (N P(i))^-beta / max_j (N P(j))^-beta, for sampled priorities p_i.

    N P(i) is proportional to p_i, so w_i = (p_i / p_min)^-beta with p_min the smallest priority over
    which the maximum is taken: `buffer`, the whole buffer (Schaul et al. 2016; the paper's SAC/TD3
    code), given as `min_priority`; `batch`, the sampled batch itself (DER's code, Kaixhin's Rainbow and
    the paper's Rainbow code). Either way every weight is in (0, 1]: weights only scale updates down."""
    if norm == "buffer":
        return (priorities / min_priority) ** -beta
    if norm == "batch":
        return (priorities / priorities.min()) ** -beta
    raise ValueError(f"unknown importance-weight normalisation {norm!r}; choose from {IS_WEIGHT_NORMS}")


def host_copy(t: torch.Tensor) -> torch.Tensor:
    """A compact copy of `t` on the CPU, made once: a view would make torch.save write the whole storage, and a GPU
    tensor's trip to the host is already a copy (`.cpu().clone()` would copy it twice)."""
    return t.clone(memory_format=torch.contiguous_format) if t.device.type == "cpu" else t.cpu()


class Diverged(ValueError):
    """A loss, a logged statistic, a parameter or a priority became NaN or infinite: the run has diverged. The
    scripts end such a run with one line, the state at the error in {script}.error.pt and the good one kept."""


class InvalidPriorities(Diverged):
    """A NaN, infinite or negative priority was handed back: the network has diverged."""


class Batch(NamedTuple):
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # the true next observation, also when the episode was truncated there
    terminations: torch.Tensor  # (B,) 1.0 only for a true terminal state: no bootstrap
    weights: torch.Tensor  # (B,) importance weights, Eq. (9); all 1 for uniform replay
    indices: np.ndarray  # (B,) buffer slots, for update_priorities (uniform replay: a tensor on the device)


class ReplayBuffer:
    def __init__(
        self,
        capacity: int,
        obs_shape: tuple,
        action_shape: tuple,
        device: torch.device,
        prioritized: bool = False,
        alpha: float = 0.7,
        eps: float = 1e-6,
        seed: int | None = None,
        is_weight_norm: str = "buffer",
    ):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        if alpha < 0 or eps <= 0:
            raise ValueError(f"need alpha >= 0 and eps > 0, got alpha={alpha}, eps={eps}")
        if is_weight_norm not in IS_WEIGHT_NORMS:
            raise ValueError(f"is_weight_norm must be one of {IS_WEIGHT_NORMS}, got {is_weight_norm!r}")
        self.is_weight_norm = is_weight_norm
        device = torch.device(device)
        self.capacity, self.device, self.prioritized = capacity, device, prioritized
        self.alpha, self.eps = alpha, eps
        # one row per transition, [s | a | r | s' | terminated], and each field a view of its columns: a
        # transition is written with one copy and a batch gathered with one index_select of whole rows
        self.obs_shape, self.action_shape = tuple(obs_shape), tuple(action_shape)
        obs_size, action_size = int(np.prod(obs_shape)), int(np.prod(action_shape))
        width = 2 * obs_size + action_size + 2
        if device.type == "cpu":  # numpy asks the kernel for huge pages for large arrays: fewer TLB misses
            self.storage = torch.from_numpy(np.zeros((capacity, width), dtype=np.float32))  # when gathering rows
        else:
            self.storage = torch.zeros((capacity, width), dtype=torch.float32, device=device)
        self._columns = []  # per field: first column, number of columns, shape of one entry
        start = 0
        columns = ((obs_size, obs_shape), (action_size, action_shape), (1, ()), (obs_size, obs_shape), (1, ()))
        for size, shape in columns:
            self._columns.append((start, size, tuple(shape)))
            start += size
        self.obs, self.actions, self.rewards, self.next_obs, self.terminations = self._fields(self.storage)
        self.pos, self.size = 0, 0  # next slot to write, number of filled slots
        self.rng = np.random.default_rng(seed)  # the stratified points of prioritised sampling
        # uniform replay draws its indices where the data lives: no host-device copy per batch
        self.index_rng = torch.Generator(device=device)
        self.index_rng.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
        if prioritized:
            self.tree = SumTree(capacity)
            self.max_sigma = 1.0  # largest raw priority sigma + eps seen so far; new transitions get it
        self._ones = {}  # cached all-ones weights per batch size, for uniform replay
        self._arange = {}  # cached 0..B-1 per batch size, for stratified sampling

    def _fields(self, rows: torch.Tensor) -> tuple:
        """The five fields of a block of rows, as views of its columns (obs, actions, rewards, next_obs,
        terminations)."""
        return tuple(rows.select(1, start) if shape == () else rows.narrow(1, start, size) if len(shape) == 1
                     else rows.narrow(1, start, size).view(len(rows), *shape) for start, size, shape in self._columns)

    def __len__(self) -> int:
        return self.size

    STORES = ("obs", "next_obs", "actions", "rewards", "terminations")

    def state_dict(self) -> dict:
        """The filled slots, the write position and the priorities, as tensors on the CPU (for a
        checkpoint; the sampling generators' states are saved with the run's other random states)."""
        state = dict(capacity=self.capacity, pos=self.pos, size=self.size,
                     **{name: host_copy(getattr(self, name)[: self.size]) for name in self.STORES})
        if self.prioritized:  # the filled slots' leaves alone (the tree of a 1e6 buffer is 32 MB when empty)
            state.update(leaves=torch.from_numpy(self.tree.leaves(self.size)), max_sigma=self.max_sigma)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore what `state_dict` saved into a buffer of the same capacity, shapes and kind."""
        saved_prioritized = "leaves" in state or "sums" in state  # "sums": the whole trees, as older checkpoints hold
        if state["capacity"] != self.capacity or saved_prioritized != self.prioritized:
            kind = lambda prioritized: "prioritised" if prioritized else "uniform"  # noqa: E731
            raise ValueError(f"a buffer of capacity {state['capacity']} ({kind(saved_prioritized)}) cannot be loaded "
                             f"into one of capacity {self.capacity} ({kind(self.prioritized)})")
        n = state["size"]
        for name in self.STORES:
            store = getattr(self, name)
            if state[name].shape[1:] != store.shape[1:]:
                raise ValueError(f"saved {name} have shape {tuple(state[name].shape[1:])}, this buffer's "
                                 f"{tuple(store.shape[1:])}")
            store[:n] = state[name].to(self.device)
        self.pos, self.size = state["pos"], n
        if self.prioritized:
            if "leaves" in state:
                self.tree.load_leaves(state["leaves"].numpy())
            else:
                self.tree.sums[:], self.tree.mins[:] = state["sums"].numpy(), state["mins"].numpy()
            self.max_sigma = state["max_sigma"]

    def _check_width(self, width: int) -> None:
        if width != self.storage.shape[1]:
            raise ValueError(f"a transition of {width} numbers does not fit this buffer's {self.storage.shape[1]} "
                             f"(obs {self.obs_shape}, actions {self.action_shape})")

    def add(self, obs, next_obs, actions, rewards, terminations) -> None:
        """Store n transitions at once (a vector-env step, or a batch of model rollouts): every argument
        has a leading dimension n <= capacity, as numpy arrays or as tensors (kept on the device)."""
        n = len(rewards)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions at once to a buffer of capacity {self.capacity}")
        fields = (obs, actions, rewards, next_obs, terminations)
        wraps = self.pos + n > self.capacity
        slots = (self.pos + np.arange(n)) % self.capacity
        where = torch.from_numpy(slots).to(self.device) if wraps else slice(self.pos, self.pos + n)
        if any(isinstance(value, torch.Tensor) for value in fields):  # e.g. model rollouts, on the device
            rows = torch.cat([torch.as_tensor(value, dtype=torch.float32, device=self.device).reshape(n, -1)
                              for value in fields], 1)
            self._check_width(rows.shape[1])
            self.storage[where] = rows
        else:  # from an env on the host: one row array, then one copy to the device
            parts = [np.reshape(value, (n, -1)) for value in fields]
            self._check_width(sum(part.shape[1] for part in parts))
            if self.device.type == "cpu" and not wraps:  # written straight into the storage
                np.concatenate(parts, axis=1, out=self.storage.numpy()[where], casting="unsafe")
            else:
                self.storage[where] = torch.from_numpy(np.concatenate(parts, 1, dtype=np.float32)).to(self.device)
        if self.prioritized:  # Algorithm 1, line 4: a new transition gets the max priority so far
            self.tree.update(slots, np.full(n, self.max_sigma**self.alpha))
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, beta: float = 1.0) -> Batch:
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if batch_size not in self._arange:
            self._arange[batch_size] = np.arange(batch_size)
            self._ones[batch_size] = torch.ones(batch_size, device=self.device)
        if self.prioritized:
            # stratified proportional sampling, Eq. (8): one point uniformly in each of B equal
            # segments of the total mass, then the leaf whose prefix-sum interval holds it
            total = self.tree.total
            points = (self._arange[batch_size] + self.rng.random(batch_size)) * (total / batch_size)
            indices = self.tree.find(np.minimum(points, np.nextafter(total, 0.0)))
            # Eq. (9), normalised by the buffer-wide or the batch's largest weight
            weights = importance_weights(self.tree.sums[self.tree.capacity + indices], self.tree.min, beta,
                                         self.is_weight_norm)
            weights = torch.from_numpy(weights.astype(np.float32)).to(self.device)
            index = torch.from_numpy(indices).to(self.device)
        else:
            index = indices = torch.randint(self.size, (batch_size,), generator=self.index_rng, device=self.device)
            weights = self._ones[batch_size]
        obs, actions, rewards, next_obs, terminations = self._fields(self.storage.index_select(0, index))
        return Batch(obs, actions, rewards, next_obs, terminations, weights, indices)

    def update_priorities(self, indices: np.ndarray, sigma) -> None:
        """Store p_i = (sigma_i + eps)^alpha for the sampled slots (Eqs. 7-8). No-op for uniform replay."""
        if not self.prioritized:
            return
        if isinstance(sigma, torch.Tensor):
            sigma = sigma.detach().cpu().numpy()
        sigma = np.asarray(sigma, dtype=np.float64)
        bad = ~np.isfinite(sigma) | (sigma < 0)
        if bad.any():
            raise InvalidPriorities(
                f"refusing to store {int(bad.sum())} invalid priorities (NaN, inf or negative), e.g. "
                f"{sigma[bad][:3].tolist()} at slots {np.asarray(indices)[bad][:3].tolist()}: the "
                "critic's errors are no longer finite (it has diverged); try a lower --learning-rate"
            )
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size and (indices.min() < 0 or indices.max() >= self.size):
            raise IndexError(f"buffer slots must lie in [0, {self.size}) (the filled ones), got "
                             f"{indices[(indices < 0) | (indices >= self.size)][:3].tolist()}")
        raw = sigma + self.eps
        self.max_sigma = max(self.max_sigma, float(raw.max()))
        self.tree.update(indices, raw**self.alpha)
