"""maper_mbpo.py: smoke runs in every replay mode with model training, rollouts and SAC updates all
happening; the ensemble's likelihood, fit and elites; rollouts' member choice; the termination
functions against the envs' own; the mixing of the two pools; the pool resize; bad input."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import maper_mbpo as mbpo
from common import ReplayBuffer
from helpers import expected_keys, run_script, scalars

# Pendulum, 600 steps: random until 200, then 2 SAC updates per step (800 in all, 80 windows of 10),
# the model trained (and rolled out from) at steps 201, 301, 401 and 501, evaluations at 300 and 600
SMOKE = ["--env-id", "Pendulum-v1", "--total-timesteps", "600", "--learning-starts", "200", "--steps-per-epoch", "200",
         "--model-train-frequency", "100", "--rollouts-per-step", "2", "--updates-per-step", "2", "--batch-size", "32",
         "--buffer-size", "1000", "--hidden-sizes", "32", "32", "--model-hidden-sizes", "16", "16", "--ensemble-size", "3",
         "--num-elites", "2", "--model-max-epochs", "5", "--loss-window", "10", "--eval-frequency", "300",
         "--eval-episodes", "1", "--no-cuda"]
KEYS = {"charts/episodic_return", "charts/episodic_length", "charts/SPS", "charts/gradient_steps_per_second",
        "losses/qf_loss", "losses/actor_loss", "losses/alpha", "losses/alpha_loss", "losses/td_error", "charts/xi_q",
        "charts/beta", "charts/q_estimate", "eval/episodic_return", "eval/q_estimate", "eval/discounted_return", "losses/model_train_loss",
        "losses/model_holdout_loss", "charts/model_epochs", "charts/rollout_horizon", "charts/model_pool_size",
        "time/model_training_s", "time/rollouts_s", "time/sac_updates_s"}
MODES = [("uniform", "none"), ("per", "none"), ("uniform", "both"), ("maper", "both"), ("maper", "reward"),
         ("maper", "transition")]


@pytest.mark.parametrize("replay,heads", MODES)
def test_smoke_every_replay_mode_trains_model_and_sac(tmp_path, replay, heads):
    run_script("maper_mbpo.py", tmp_path, *SMOKE, "--replay", replay, "--model-heads", heads, "--run-name", "smoke",
               "--save-model")
    logged = scalars(tmp_path / "runs" / "smoke")
    wanted, unwanted = expected_keys(KEYS, heads, replay)
    assert wanted <= set(logged), wanted - set(logged)
    assert not unwanted & set(logged)
    assert len(logged["losses/qf_loss"]) == 80 and len(logged["eval/episodic_return"]) == 2
    assert len(logged["charts/model_epochs"]) == 4 and min(logged["charts/model_epochs"]) >= 1
    assert logged["charts/model_pool_size"] == [200, 400, 400, 400]  # 200 rollouts of horizon 1, room for 2 batches
    for tag, values in logged.items():
        assert np.all(np.isfinite(values)), tag
    saved = torch.load(tmp_path / "runs" / "smoke" / "maper_mbpo.pt", weights_only=True)
    assert saved["args"]["replay"] == replay and saved["args"]["per_alpha"] == 0.5  # Table B.2's default filled in
    assert saved["q_optimizer"]["state"][0]["step"] == 800 == saved["actor_optimizer"]["state"][0]["step"]
    assert saved["model_optimizer"]["state"][0]["step"] > 0
    mbpo.Ensemble(3, 1, (16, 16), 3).load_state_dict(saved["model"])
    mbpo.MaCN(3, 1, (32, 32), heads in ("both", "reward"), heads in ("both", "transition")).load_state_dict(saved["qf1"])


def test_same_seed_gives_the_same_run_and_evaluating_does_not_change_it(tmp_path):
    logged = {}
    for name, evals in (("a", "1"), ("b", "1"), ("no_eval", "0")):
        run_script("maper_mbpo.py", tmp_path, *SMOKE, "--run-name", name, "--eval-episodes", evals)
        logged[name] = scalars(tmp_path / "runs" / name)
    assert len(logged["a"]["eval/episodic_return"]) == 2 and "eval/episodic_return" not in logged["no_eval"]
    for key in ("charts/episodic_return", "losses/qf_loss", "losses/actor_loss", "losses/model_train_loss",
                "eval/episodic_return"):
        assert logged["a"][key] == logged["b"][key], key
        if key != "eval/episodic_return":  # evaluating draws nothing from the training run's random streams
            assert logged["a"][key] == logged["no_eval"][key], key


def test_model_loss_is_the_gaussian_nll():
    torch.manual_seed(0)
    model = mbpo.Ensemble(3, 2, (8,), 4)
    x, y = torch.randn(4, 16, 5), torch.randn(4, 16, 4)
    _, nll = mbpo.model_loss(model, x, y, [0.0, 0.0])
    mean, logvar = model(x)
    log_prob = torch.distributions.Normal(mean, (0.5 * logvar).exp()).log_prob(y)
    # ours drops the constants: 2 * (-log N) - log(2 pi), averaged; nll is per member
    expected = (2 * -log_prob - np.log(2 * np.pi)).mean((1, 2)).mean()
    torch.testing.assert_close(nll, expected)


def test_log_variance_stays_within_its_learned_bounds():
    model = mbpo.Ensemble(3, 1, (8,), 2)
    with torch.no_grad():
        model.weights[-1].mul_(1e4)  # extreme raw outputs
    _, logvar = model(torch.randn(2, 64, 4) * 10)
    # soft bounds: the lower softplus lifts the top by softplus(10.5) - 10.5 = 3e-5 at most
    assert (logvar <= model.max_logvar + 1e-4).all() and (logvar >= model.min_logvar).all()
    assert logvar.max() > 0.4 and logvar.min() < -9.9  # and it reaches close to both


def linear_system(n: int, seed: int = 0):
    """s' = s + A s + B a, r = c.s: a system the ensemble must fit almost exactly."""
    rng = np.random.default_rng(seed)
    a_mat, b_mat, c = rng.normal(0, 0.3, (3, 3)), rng.normal(0, 0.3, (3, 2)), rng.normal(0, 1, 3)
    s, a = rng.normal(0, 1, (n, 3)), rng.uniform(-1, 1, (n, 2))
    inputs = torch.tensor(np.hstack([s, a]), dtype=torch.float32)
    targets = torch.tensor(np.hstack([(s @ c)[:, None], s @ a_mat.T + a @ b_mat.T]), dtype=torch.float32)
    return inputs, targets


def model_args(**overrides):
    return mbpo.Args(ensemble_size=5, num_elites=3, model_batch_size=64, **{"model_max_epochs": 60, **overrides})


def test_ensemble_fits_a_linear_system_and_picks_elites_by_holdout_error():
    torch.manual_seed(0)
    inputs, targets = linear_system(2000)
    args = model_args()
    model = mbpo.Ensemble(3, 2, (32, 32), args.ensemble_size)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    elites, train_nll, holdout_mse, epochs = mbpo.train_model(model, optimizer, inputs, targets, args,
                                                              np.random.default_rng(0))
    assert holdout_mse < 0.01 * targets.var(0).mean().item()  # under 1% of the targets' variance
    assert train_nll < -2 and epochs >= 10
    # spoil one member; with a zero learning rate training changes nothing, so elites = the others
    with torch.no_grad():
        for w in model.weights:
            w[1].add_(torch.randn_like(w[1]))
    frozen = torch.optim.Adam(model.parameters(), lr=0.0)
    elites, _, holdout_mse, _ = mbpo.train_model(model, frozen, inputs, targets, model_args(model_max_epochs=1),
                                                 np.random.default_rng(1))
    errors = mbpo.holdout_errors(model, inputs, targets)  # on all data: the spoilt member is far worse
    assert 1 not in elites.tolist() and len(elites) == 3
    assert errors[1] > 10 * errors[elites].max()


def test_model_step_gives_each_row_one_elite_and_scatters_back():
    model = mbpo.Ensemble(2, 1, (4,), 4)
    with torch.no_grad():
        for w, b in zip(model.weights, model.biases):
            w.zero_()
            b.zero_()
        for m in range(4):  # member m predicts r = m and s' - s = 10 m, with the smallest variance
            model.biases[-1][m, 0, :3] = torch.tensor([m, 10.0 * m, 10.0 * m])
            model.biases[-1][m, 0, 3:] = -100.0
    obs = torch.arange(1001, dtype=torch.float32)[:, None].repeat(1, 2)  # rows told apart by their state
    elites = torch.tensor([1, 3])
    torch.manual_seed(0)
    rewards, next_obs = mbpo.model_step(model, elites, obs, torch.zeros(1001, 1))
    member = rewards.round()
    assert set(member.tolist()) == {1.0, 3.0}
    assert abs((member == 1).sum().item() - 500) <= 1  # equal groups
    torch.testing.assert_close(next_obs, obs + 10 * member[:, None], atol=0.05, rtol=0)  # each row its own s (std e^-5)
    rewards, next_obs = mbpo.model_step(model, torch.tensor([0, 1, 2]), obs[:2], torch.zeros(2, 1))  # fewer rows than elites
    assert rewards.shape == (2,) and next_obs.shape == (2, 2)


def recorded_steps(env_id: str, steps: int, seed: int = 0):
    env = gym.make(env_id)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    next_obs, terminated = [], []
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        next_obs.append(obs)
        terminated.append(term)
        if term or trunc:
            env.reset()
    env.close()
    return torch.tensor(np.array(next_obs), dtype=torch.float32), np.array(terminated)


@pytest.mark.parametrize("env_id,steps,min_terminals", [
    ("Hopper-v5", 1500, 20), ("Walker2d-v5", 1500, 10), ("Humanoid-v5", 600, 10), ("InvertedPendulum-v5", 500, 20),
    ("Ant-v5", 500, 0), ("HalfCheetah-v5", 300, 0), ("Hopper-v4", 500, 5), ("Pendulum-v1", 300, 0)])
def test_termination_functions_agree_with_the_envs(env_id, steps, min_terminals):
    next_obs, terminated = recorded_steps(env_id, steps)
    predicted = mbpo.TERMINATION[mbpo.SUPPORTED[env_id]](next_obs).numpy()
    np.testing.assert_array_equal(predicted, terminated)
    assert terminated.sum() >= min_terminals  # the envs that can end did end, often


def test_termination_functions_on_hand_made_states():
    hopper = torch.tensor([[1.2, 0.0] + [0.0] * 9, [0.6, 0.0] + [0.0] * 9, [1.2, 0.3] + [0.0] * 9,
                           [1.2, 0.0] + [150.0] + [0.0] * 8, [np.nan] + [0.0] * 10])
    assert mbpo.TERMINATION["Hopper"](hopper).tolist() == [False, True, True, True, True]
    ant = torch.zeros(3, 105)
    ant[:, 0] = torch.tensor([0.5, 1.1, 0.5])
    ant[2, 50] = np.inf
    assert mbpo.TERMINATION["Ant"](ant).tolist() == [False, True, True]


def test_rollout_horizon_schedule():
    assert [mbpo.horizon((20, 100, 1, 15), e) for e in (0, 20, 21, 60, 100, 300)] == [1, 1, 1, 8, 15, 15]
    assert mbpo.horizon((1, 1, 1, 1), 50) == 1


def filled(capacity: int, n: int, reward: float, prioritized=True, seed=0) -> ReplayBuffer:
    rb = ReplayBuffer(capacity, (2,), (1,), torch.device("cpu"), prioritized=prioritized, alpha=0.5, seed=seed)
    rb.add(np.arange(2 * n).reshape(n, 2), np.zeros((n, 2)), np.zeros((n, 1)), np.full(n, reward), np.zeros(n))
    return rb


def test_each_batch_mixes_the_pools_by_the_real_ratio_with_each_pools_weights():
    real, model = filled(100, 50, reward=1.0), filled(1000, 500, reward=0.0, seed=1)
    real.update_priorities(np.arange(50), np.linspace(0.1, 5, 50))
    model.update_priorities(np.arange(500), np.linspace(0.1, 5, 500))
    n_real = int(256 * 0.05)
    batch = mbpo.mixed_batch(real, model, n_real, 256 - n_real, beta=0.4)
    assert n_real == 12 and len(batch.rewards) == 256 and len(batch.indices) == 256
    np.testing.assert_array_equal(batch.rewards.numpy(), [1.0] * 12 + [0.0] * 244)
    # Eq. (9) within each pool, normalised by that pool's own smallest priority
    for part, pool in ((slice(0, 12), real), (slice(12, 256), model)):
        expected = (pool.tree[batch.indices[part]] / pool.tree.min) ** -0.4
        np.testing.assert_allclose(batch.weights[part].numpy(), expected, rtol=1e-6)
    only_model = mbpo.mixed_batch(real, model, 0, 32, beta=1.0)
    assert len(only_model.rewards) == 32 and (only_model.rewards == 0).all()


def test_resized_pool_keeps_the_newest_transitions_and_their_priorities():
    pool = filled(8, 8, reward=0.0)
    pool.add(np.full((3, 2), 99.0), np.zeros((3, 2)), np.zeros((3, 1)), np.ones(3), np.zeros(3))  # wraps: slots 0-2
    pool.update_priorities(np.arange(8), np.arange(8, dtype=float))
    bigger = mbpo.resized(pool, 20)
    assert len(bigger) == 8 and bigger.capacity == 20
    order = (pool.pos + np.arange(8)) % 8  # oldest first
    np.testing.assert_array_equal(bigger.obs[:8].numpy(), pool.obs[order].numpy())
    np.testing.assert_allclose(bigger.tree[np.arange(8)], pool.tree[order])
    smaller = mbpo.resized(pool, 4)
    np.testing.assert_array_equal(smaller.rewards.numpy(), [0.0, 1.0, 1.0, 1.0])  # the newest four
    assert smaller.max_sigma == pool.max_sigma



def test_a_resize_in_chunks_gives_the_pool_that_adding_every_kept_transition_gives(monkeypatch):
    """The chunked copy (3 rows at a time here) against the plain rebuild: the same rows, positions and tree."""
    pool = filled(8, 8, reward=0.0)
    pool.add(np.random.default_rng(0).random((5, 2)), np.zeros((5, 2)), np.zeros((5, 1)), np.arange(5.0), np.zeros(5))
    pool.update_priorities(np.arange(8), np.arange(8, dtype=float))
    monkeypatch.setattr(mbpo, "RESIZE_CHUNK", 3)
    for capacity in (5, 8, 20):
        chunked = mbpo.resized(pool, capacity)
        keep = min(len(pool), capacity)
        slots = (pool.pos - keep + np.arange(keep)) % pool.capacity
        plain = ReplayBuffer(capacity, (2,), (1,), torch.device("cpu"), True, pool.alpha, pool.eps)
        index = torch.from_numpy(slots)
        plain.add(pool.obs[index], pool.next_obs[index], pool.actions[index], pool.rewards[index], pool.terminations[index])
        plain.tree.update(np.arange(keep), pool.tree[slots])
        assert torch.equal(chunked.storage, plain.storage) and (chunked.pos, chunked.size) == (plain.pos, plain.size)
        assert np.array_equal(chunked.tree.sums, plain.tree.sums) and np.array_equal(chunked.tree.mins, plain.tree.mins)


@pytest.mark.parametrize("flags,message", [
    (["--env-id", "CartPole-v1"], "no termination function"),
    (["--env-id", "HopperBulletEnv-v0"], "Supported: Ant-v4"),
    (["--env-id", "ALE/Pong-v5"], "Atari"),
    (["--num-elites", "8"], "larger than --ensemble-size"),
    (["--real-ratio", "1.5"], "--real-ratio"),
    (["--replay", "maper", "--model-heads", "none"], "needs at least one model head"),
    (["--learning-starts", "700"], "leaves no training steps"),
    (["--rollout-schedule", "50", "20", "1", "5"], "epoch_b >= epoch_a"),
    (["--per-beta", "2"], "--per-beta"),
])
def test_bad_input_is_refused_at_start_up(tmp_path, flags, message):
    result = run_script("maper_mbpo.py", tmp_path, *SMOKE, *flags, check=False)
    assert result.returncode != 0 and message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "runs").exists()  # nothing half-done
