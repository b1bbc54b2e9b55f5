"""The sum/min tree and the prioritised buffer on it, checked against hand computations."""

import numpy as np
import pytest
import torch

from common import ReplayBuffer, SumTree, importance_weights


def assert_consistent(tree: SumTree):
    """Every internal node is the sum (min) of its two children."""
    internal = np.arange(1, tree.capacity)
    np.testing.assert_allclose(tree.sums[internal], tree.sums[2 * internal] + tree.sums[2 * internal + 1])
    np.testing.assert_array_equal(tree.mins[internal], np.minimum(tree.mins[2 * internal], tree.mins[2 * internal + 1]))


def filled_buffer(priorities, alpha=1.0, eps=1e-6, seed=0):
    n = len(priorities)
    rb = ReplayBuffer(n, (2,), (1,), torch.device("cpu"), prioritized=True, alpha=alpha, eps=eps, seed=seed)
    rb.add(np.arange(2 * n).reshape(n, 2), np.zeros((n, 2)), np.zeros((n, 1)), np.arange(n), np.zeros(n))
    rb.update_priorities(np.arange(n), np.asarray(priorities, dtype=np.float64))
    return rb


def test_capacity_is_rounded_up_to_a_power_of_two():
    assert SumTree(5).capacity == 8 and SumTree(8).capacity == 8 and SumTree(1).capacity == 1


@pytest.mark.parametrize("dense_levels", [1, 10])
def test_find_returns_the_leaf_whose_prefix_interval_holds_the_query(dense_levels):
    tree = SumTree(5, dense_levels)
    tree.update(np.arange(5), np.array([1.0, 0.0, 2.0, 3.0, 4.0]))  # prefix sums 0, 1, 1, 3, 6, 10
    queries = np.array([0.0, 0.999, 1.0, 2.999, 3.0, 5.999, 6.0, 9.999])
    np.testing.assert_array_equal(tree.find(queries), [0, 0, 2, 2, 3, 3, 4, 4])  # leaf 1 (p = 0) never


@pytest.mark.parametrize("dense_levels", [1, 10])  # descending node by node, or entering by a prefix sum
def test_find_never_lands_on_an_empty_leaf_at_the_top_end(dense_levels):
    tree = SumTree(6, dense_levels)  # leaves 3..7 stay empty
    tree.update(np.arange(3), np.array([0.1, 0.2, 0.3]))
    assert tree.find(np.array([tree.total, np.nextafter(tree.total, 0)])).tolist() == [2, 2]


def test_batch_update_with_duplicate_indices_keeps_totals_right():
    tree = SumTree(10)
    tree.update(np.arange(10), np.ones(10))
    tree.update(np.array([3, 3, 7, 3, 9, 9]), np.array([5.0, 6.0, 2.0, 0.5, 4.0, 8.0]))  # last one wins
    expected = np.ones(10)
    expected[[3, 7, 9]] = [0.5, 2.0, 8.0]
    np.testing.assert_allclose(tree[np.arange(10)], expected)
    assert tree.total == pytest.approx(expected.sum())  # 7 + 0.5 + 2 + 8
    assert tree.min == 0.5
    assert_consistent(tree)


def test_min_tree_ignores_empty_leaves_and_follows_updates():
    tree = SumTree(7)
    assert tree.min == np.inf and tree.total == 0
    tree.update(np.array([0, 1]), np.array([3.0, 2.0]))
    assert tree.min == 2.0
    tree.update(np.array([1]), np.array([4.0]))
    assert tree.min == 3.0
    tree.update(np.array([0]), np.array([0.0]))  # emptied again (the frame replay does this): not the minimum
    assert tree.min == 4.0 and tree.total == 4.0
    assert_consistent(tree)


def test_sampling_frequencies_match_p_alpha():
    sigma = np.array([0.1, 0.5, 1.0, 2.0, 4.0, 0.0, 3.0])
    alpha = 0.7
    rb = filled_buffer(sigma, alpha=alpha)
    expected = (sigma + 1e-6) ** alpha / ((sigma + 1e-6) ** alpha).sum()  # Eq. (8)
    draws, batch = 400, 256
    counts = np.zeros(len(sigma))
    for _ in range(draws):
        counts += np.bincount(rb.sample(batch, beta=0.4).indices, minlength=len(sigma))
    n = draws * batch
    freq = counts / n
    # stratification only lowers the variance below the binomial one: 4 binomial standard errors
    tolerance = 4 * np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(freq - expected) <= tolerance + 1e-12), (freq, expected)
    assert counts[5] < draws  # p = eps^0.7 ~ 6e-5: almost never


def test_sampling_is_stratified():
    rb = filled_buffer(np.ones(4))  # equal mass: segment j of 4 covers exactly leaf j
    for _ in range(50):
        assert sorted(rb.sample(4).indices.tolist()) == [0, 1, 2, 3]
        assert np.bincount(rb.sample(8).indices, minlength=4).tolist() == [2, 2, 2, 2]


def test_importance_weights_against_hand_computation():
    sigma = np.array([0.5, 1.0, 2.0, 4.0])
    alpha, beta, eps = 0.5, 0.6, 1e-6
    rb = filled_buffer(sigma, alpha=alpha, eps=eps)
    p = (sigma + eps) ** alpha
    P = p / p.sum()  # Eq. (8)
    N = len(sigma)
    w_all = (N * P) ** -beta / ((N * P) ** -beta).max()  # Eq. (9), normalised over the whole buffer
    batch = rb.sample(64, beta)
    np.testing.assert_allclose(batch.weights.numpy(), w_all[batch.indices], rtol=1e-6)
    assert batch.weights.dtype == torch.float32 and batch.weights.max() <= 1.0
    # by hand for the largest priority: (sqrt(4)/sqrt(0.5))^-0.6 = 2^-0.9
    assert w_all[3] == pytest.approx(2**-0.9, rel=1e-5)


def test_batch_normalised_importance_weights_against_hand_computation():
    # p = 1, 2, 4 sampled, the buffer's smallest 0.5, beta = 0.5
    p, beta = np.array([1.0, 2.0, 4.0]), 0.5
    np.testing.assert_allclose(importance_weights(p, 0.5, beta, "buffer"), [2**-0.5, 0.5, 8**-0.5])
    np.testing.assert_allclose(importance_weights(p, 0.5, beta, "batch"), [1.0, 2**-0.5, 0.5])  # DER's rule
    with pytest.raises(ValueError, match="unknown importance-weight"):
        importance_weights(p, 0.5, beta, "max")
    # in the buffer: each batch's own largest weight is 1, the ratios within it those of Eq. (9)
    sigma = np.array([0.5, 1.0, 2.0, 4.0])
    rb = filled_buffer(sigma, alpha=0.5, eps=1e-6)
    rb.is_weight_norm = "batch"
    batch = rb.sample(3, 0.6)
    q = (sigma[batch.indices] + 1e-6) ** 0.5
    np.testing.assert_allclose(batch.weights.numpy(), (q / q.min()) ** -0.6, rtol=1e-6)
    assert batch.weights.max() == 1.0
    with pytest.raises(ValueError, match="is_weight_norm"):
        ReplayBuffer(4, (1,), (1,), torch.device("cpu"), prioritized=True, is_weight_norm="max")


def test_new_transitions_get_the_max_priority_seen_so_far():
    rb = ReplayBuffer(8, (1,), (1,), torch.device("cpu"), prioritized=True, alpha=0.7, eps=1e-6)
    one = (np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    rb.add(*one)
    assert rb.tree[0] == pytest.approx(1.0)  # starts at 1.0
    rb.update_priorities(np.array([0]), np.array([3.0]))
    rb.add(*one)
    assert rb.tree[1] == pytest.approx((3.0 + 1e-6) ** 0.7)
    rb.update_priorities(np.array([0, 1]), np.array([0.1, 0.2]))  # the max seen stays 3
    rb.add(*one)
    assert rb.tree[2] == pytest.approx((3.0 + 1e-6) ** 0.7)


def test_wrap_around_overwrites_the_oldest_and_resets_its_priority():
    rb = ReplayBuffer(5, (1,), (1,), torch.device("cpu"), prioritized=True, alpha=1.0)
    for t in range(5):
        rb.add(np.full((1, 1), t), np.full((1, 1), t + 1), np.zeros((1, 1)), np.array([t]), np.zeros(1))
    rb.update_priorities(np.arange(5), np.array([0.1, 0.2, 0.3, 0.4, 9.0]))
    rb.add(np.array([[5.0], [6.0]]), np.array([[6.0], [7.0]]), np.zeros((2, 1)), np.array([5, 6]), np.zeros(2))
    assert len(rb) == 5 and rb.pos == 2
    assert rb.obs[:, 0].tolist() == [5, 6, 2, 3, 4]
    assert rb.rewards.tolist() == [5, 6, 2, 3, 4]
    np.testing.assert_allclose(rb.tree[np.arange(5)], [9.0, 9.0, 0.3, 0.4, 9.0], rtol=1e-5)
    assert rb.tree.total == pytest.approx(27.7, rel=1e-5)
    assert_consistent(rb.tree)
    assert set(rb.sample(256).indices.tolist()) <= set(range(5))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -0.5])
def test_invalid_priorities_are_refused_and_not_written(bad):
    rb = filled_buffer(np.ones(4))
    before = rb.tree.sums.copy()
    with pytest.raises(ValueError, match="NaN, inf or negative"):
        rb.update_priorities(np.array([0, 1]), np.array([1.0, bad]))
    np.testing.assert_array_equal(rb.tree.sums, before)


def test_uniform_mode_has_the_same_interface():
    rb = ReplayBuffer(10, (3,), (2,), torch.device("cpu"), prioritized=False, seed=0)
    rb.add(np.ones((4, 3)), np.ones((4, 3)), np.ones((4, 2)), np.arange(4), np.array([0, 0, 1, 0]))
    batch = rb.sample(32, beta=0.4)
    assert batch.obs.shape == (32, 3) and batch.actions.shape == (32, 2) and batch.rewards.shape == (32,)
    assert torch.equal(batch.weights, torch.ones(32)) and set(batch.indices.tolist()) <= {0, 1, 2, 3}
    rb.update_priorities(batch.indices, np.full(32, np.nan))  # no priorities: nothing to check or store
    counts = np.bincount(np.concatenate([rb.sample(256).indices for _ in range(40)]), minlength=4)
    assert np.all(np.abs(counts / counts.sum() - 0.25) < 4 * np.sqrt(0.25 * 0.75 / counts.sum()))


@pytest.mark.parametrize("index", [-1, 5, 7])  # -1 would write inner node 7; 5..7 are padding leaves of SumTree(5)
def test_out_of_range_tree_indices_are_refused_and_nothing_is_written(index):
    tree = SumTree(5)
    tree.update(np.arange(5), np.ones(5))
    before = tree.sums.copy()
    with pytest.raises(IndexError, match=r"must lie in \[0, 5\)"):
        tree.update(np.array([0, index]), np.array([3.0, 3.0]))
    with pytest.raises(IndexError, match=r"must lie in \[0, 5\)"):
        tree[[index]]
    np.testing.assert_array_equal(tree.sums, before)
    assert tree.total == 5.0


def test_priorities_of_unfilled_buffer_slots_are_refused():
    rb = ReplayBuffer(8, (2,), (1,), torch.device("cpu"), prioritized=True)
    rb.add(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 1)), np.zeros(3), np.zeros(3))
    with pytest.raises(IndexError, match=r"\[0, 3\)"):  # slot 3 is empty: it must never become sampleable
        rb.update_priorities(np.array([3]), np.array([1.0]))
    assert rb.tree[np.arange(3)].tolist() == [1.0, 1.0, 1.0] and rb.tree.total == 3.0


def reference_find(leaves: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The leaf i with sum(p[:i]) <= u < sum(p[:i+1]), by a plain prefix sum over the leaves."""
    return np.searchsorted(np.cumsum(leaves), u, side="right")


@pytest.mark.parametrize("size", [3, 1000, 5000])
def test_dense_top_levels_and_the_single_path_give_the_node_by_node_tree_bit_for_bit(size):
    """SumTree(dense_levels=1) repairs every level node by node; larger values rebuild the top levels
    whole and enter find() through a prefix sum; single indices take the leaf-to-root path. All must
    leave the same float64 nodes and answer the same queries."""
    rng = np.random.default_rng(size)
    trees = [SumTree(size, dense_levels=levels) for levels in (1, 3, 10, 40)]
    for _ in range(40):
        n = int(rng.choice([1, 2, 7, 256]))
        indices = rng.integers(0, size, n)  # duplicates included: the last one wins
        priorities = rng.random(n) * (rng.random(n) > 0.2)  # some zeros: empty leaves, never the minimum
        for tree in trees:
            tree.update(indices, priorities)
        for tree in trees[1:]:
            np.testing.assert_array_equal(tree.sums, trees[0].sums)
            np.testing.assert_array_equal(tree.mins, trees[0].mins)
        assert_consistent(trees[-1])
        leaves = trees[0][np.arange(size)]
        if leaves.sum() == 0:
            continue
        u = np.sort(rng.random(300)) * trees[0].total
        expected = reference_find(leaves, u)
        for tree in trees:
            found = tree.find(u)
            assert np.all(leaves[found] > 0)
            # away from interval ends (rounding may differ there) the leaf is the reference's
            away = np.abs(np.cumsum(leaves)[np.minimum(expected, size - 1)] - u) > 1e-9
            np.testing.assert_array_equal(found[away], expected[away])


def test_find_on_an_empty_tree_is_refused():
    with pytest.raises(ValueError, match="no mass"):
        SumTree(4).find(np.array([0.0]))


def test_uniform_indices_come_from_the_buffers_own_seeded_generator():
    def draws(seed):
        rb = ReplayBuffer(10, (3,), (2,), torch.device("cpu"), prioritized=False, seed=seed)
        rb.add(np.ones((6, 3)), np.ones((6, 3)), np.ones((6, 2)), np.arange(6), np.zeros(6))
        torch.manual_seed(123)  # the global torch stream plays no part
        return rb.sample(64).indices
    assert isinstance(draws(0), torch.Tensor) and torch.equal(draws(0), draws(0))
    assert not torch.equal(draws(0), draws(1))


def test_a_transition_is_one_row_and_a_batch_reads_each_field_back():
    rb = ReplayBuffer(4, (2, 3), (2,), torch.device("cpu"), prioritized=True)
    obs = np.arange(24, dtype=np.float64).reshape(4, 2, 3)
    rb.add(obs, obs + 100, np.array([[1, 2], [3, 4], [5, 6], [7, 8]]), np.array([0.5, 1.5, 2.5, 3.5]),
           np.array([False, True, False, True]))
    assert rb.storage.shape == (4, 2 * 6 + 2 + 2)
    np.testing.assert_array_equal(rb.storage[1].numpy(), [*range(6, 12), 3, 4, 1.5, *range(106, 112), 1.0])
    batch = rb.sample(8)
    i = torch.as_tensor(batch.indices)
    assert batch.obs.shape == (8, 2, 3) and batch.next_obs.shape == (8, 2, 3)
    np.testing.assert_array_equal(batch.obs.numpy(), obs[batch.indices])
    np.testing.assert_array_equal(batch.next_obs.numpy(), obs[batch.indices] + 100)
    np.testing.assert_array_equal(batch.rewards.numpy(), (i.numpy() + 0.5))
    np.testing.assert_array_equal(batch.terminations.numpy(), i.numpy() % 2)
    np.testing.assert_array_equal(batch.actions.numpy(), np.stack([2 * i.numpy() + 1, 2 * i.numpy() + 2], 1))
    # tensors (model rollouts on the device) go through torch; a wrapping add through an index
    rb.add(torch.zeros(3, 2, 3), torch.ones(3, 2, 3), torch.zeros(3, 2), torch.full((3,), 9.0), torch.zeros(3))
    assert rb.rewards.tolist() == [9.0, 9.0, 9.0, 3.5] and rb.pos == 3
    rb.add(np.zeros((2, 2, 3)), np.ones((2, 2, 3)), np.zeros((2, 2)), np.array([8.0, 7.0]), np.ones(2))
    assert rb.rewards.tolist() == [7.0, 9.0, 9.0, 8.0] and rb.terminations.tolist() == [1, 0, 0, 1] and rb.pos == 1
    rb.add(torch.zeros(4, 2, 3), torch.ones(4, 2, 3), torch.zeros(4, 2), torch.arange(4.0), torch.zeros(4))
    assert rb.rewards.tolist() == [3.0, 0.0, 1.0, 2.0] and rb.pos == 1
    with pytest.raises(ValueError, match="does not fit"):
        rb.add(np.zeros((1, 5)), np.zeros((1, 5)), np.zeros((1, 2)), np.zeros(1), np.zeros(1))
    state = rb.state_dict()  # copies of the filled rows, not views of the whole storage
    assert all(state[name].is_contiguous() and state[name].untyped_storage().nbytes() == state[name].nbytes
               for name in rb.STORES)


def test_a_tree_rebuilt_from_its_filled_leaves_is_the_same_tree_bit_for_bit():
    """What a checkpoint keeps of a buffer's tree: the filled leaves; every other node comes back exactly."""
    rng = np.random.default_rng(0)
    tree = SumTree(1000)
    tree.update(np.arange(700), rng.random(700))  # a batch, then single new transitions, then a batch again
    for i in range(700, 737):
        tree.update(np.array([i]), rng.random(1))
    tree.update(rng.integers(0, 737, 256), rng.random(256) * 3)
    again = SumTree(1000)
    again.load_leaves(tree.leaves(737))
    assert np.array_equal(again.sums, tree.sums) and np.array_equal(again.mins, tree.mins)
    assert len(tree.leaves(737)) == 737
