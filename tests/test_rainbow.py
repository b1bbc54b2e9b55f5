"""maper_rainbow.py: the frame replay's n-step returns and stacks against hand-built episodes (episode
ends inside the window, a lost life, wrap-around), its memory per transition, the C51 projection by
hand, MaCN's action-conditioned heads, smoke runs in every replay mode, bad input."""

import random

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import maper_rainbow as rainbow
from helpers import expected_keys, run_script, scalars

GAMMA = 0.5


def frame(value: int) -> np.ndarray:
    return np.full((84, 84), value, np.uint8)


def play(rb, episodes):
    """episodes: lists of (reward, terminal) per step plus how each ends ('terminated'/'truncated').
    Frame values are 20 * episode + step + 1 (0 stays the padding), the final frame's included."""
    for e, (steps, how) in enumerate(episodes):
        for t, (reward, life_lost) in enumerate(steps):
            last = t == len(steps) - 1
            end = last
            terminal = life_lost or (last and how == "terminated")
            rb.add(frame(20 * e + t + 1), t % 3, reward, terminal, end, final_frame=frame(20 * e + t + 2) if end else None)


def sampleable(rb) -> np.ndarray:
    return np.flatnonzero(rb.tree[np.arange(rb.capacity)] > 0)


def stack_values(states) -> np.ndarray:
    return states[:, :, 0, 0].numpy().astype(int)  # (B, HISTORY): one value per frame


# episode 0: 5 steps, a life lost after step 1, terminated at the end; episode 1: 3 steps, truncated
EPISODES = [([(1.0, False), (2.0, True), (3.0, False), (4.0, False), (5.0, False)], "terminated"),
            ([(1.0, False), (1.0, False), (1.0, False)], "truncated")]


def test_every_step_of_every_episode_is_a_transition_and_no_final_frame_is():
    rb = rainbow.FrameReplay(100, n_step=3, gamma=GAMMA, device="cpu", prioritized=True)
    play(rb, EPISODES)
    # slots 0-4 episode 0, 5 its final frame, 6-8 episode 1, 9 its final frame
    np.testing.assert_array_equal(sampleable(rb), [0, 1, 2, 3, 4, 6, 7, 8])


def test_n_step_returns_discounts_and_bootstrap_states_by_hand():
    rb = rainbow.FrameReplay(100, n_step=3, gamma=GAMMA, device="cpu", prioritized=True)
    play(rb, EPISODES)
    slots = np.array([0, 1, 2, 3, 4, 6, 7, 8])
    states, actions, returns, discounts, next_states = rb.transitions(slots)
    g = GAMMA
    expected_returns = [1 + g * 2,  # slot 0: stops at the lost life after step 1
                        2,  # slot 1: the lost life itself
                        3 + g * 4 + g * g * 5,  # slot 2: three steps, the last one terminal
                        4 + g * 5, 5,  # slots 3, 4: cut by the game over
                        1 + g + g * g, 1 + g, 1]  # episode 1: cut by the truncation
    expected_discounts = [0, 0, 0, 0, 0, g**3, g**2, g]  # terminal: no bootstrap; truncated: from the final frame
    np.testing.assert_allclose(returns.numpy(), expected_returns, rtol=1e-6)
    np.testing.assert_allclose(discounts.numpy(), expected_discounts, rtol=1e-6)
    np.testing.assert_array_equal(actions.numpy(), [0, 1, 2, 0, 1, 0, 1, 2])
    # newest frame of each bootstrap state: slot t + m (m = steps counted), the final frame after an end
    np.testing.assert_array_equal(stack_values(next_states)[:, -1], [3, 3, 6, 6, 6, 24, 24, 24])


def test_stacks_pad_with_zeros_before_the_episode_start_and_never_mix_episodes():
    rb = rainbow.FrameReplay(100, n_step=3, gamma=GAMMA, device="cpu", prioritized=False)
    play(rb, EPISODES)
    states = stack_values(rb.states(np.array([0, 2, 4, 5, 6, 8, 9])))
    np.testing.assert_array_equal(states, [[0, 0, 0, 1], [0, 1, 2, 3], [2, 3, 4, 5], [3, 4, 5, 6],
                                           [0, 0, 0, 21], [0, 21, 22, 23], [21, 22, 23, 24]])


def test_wrap_around_empties_overwritten_slots_and_the_states_that_lost_a_frame():
    rb = rainbow.FrameReplay(16, n_step=3, gamma=GAMMA, device="cpu", prioritized=True)
    long_episode = [([(0.0, False)] * 12, "terminated"), ([(0.0, False)] * 8, "truncated")]
    # episode 0 in slots 0-11 and its final frame in 12; episode 1 in 13-15 and 0-4, its final frame in 5
    play(rb, long_episode)
    valid = sampleable(rb)
    states, _, _, _, next_states = rb.transitions(valid)
    values, nexts = stack_values(states), stack_values(next_states)
    for state, nxt in zip(values, nexts):
        real = state[state > 0]
        assert np.all(np.diff(real) == 1)  # consecutive frames of one episode
        assert real[-1] // 20 == nxt[-1] // 20  # the bootstrap state is in the same episode
    # 6-8 (episode 0) lost frames to the overwrite, 5 and 12 are final frames; 9-11 keep theirs
    assert set(valid) == {9, 10, 11, 13, 14, 15, 0, 1, 2, 3, 4}


def test_memory_per_stored_transition_fits_a_1e6_replay_in_7_5_gb():
    rb = rainbow.FrameReplay(100_000, n_step=20, gamma=0.99, device="cpu", prioritized=True)
    per_slot = rb.bytes_per_slot()
    assert 84 * 84 <= per_slot < 84 * 84 + 100  # one frame, not two stacks of four (56 KB)
    assert per_slot * 1_000_000 < 7.5e9


def test_c51_projection_by_hand():
    support = torch.tensor([-1.0, 0.0, 1.0])
    probs = torch.tensor([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    returns, discounts = torch.tensor([0.5, 0.0, 0.9]), torch.tensor([0.5, 0.0, 1.0])
    m = rainbow.project_distribution(returns, discounts, probs, support, float(support[0]), float(support[-1]))
    # row 0: atoms land on 0, 0.5, 1: 0.2 on atom 1; 0.3 split 0.15/0.15 between atoms 1 and 2; 0.5 on atom 2
    # row 1: no bootstrap, G = 0 exactly: all mass on atom 1
    # row 2: 0.9 + z = -0.1, 0.9, 1.9 -> clamped 1.0: 0.2 as 0.1/0.9 on atoms 0/1, 0.3 as 0.1/0.9 on 1/2, 0.5 on 2
    expected = torch.tensor([[0.0, 0.35, 0.65], [0.0, 1.0, 0.0], [0.02, 0.18 + 0.03, 0.27 + 0.5]])
    torch.testing.assert_close(m, expected)


def test_model_heads_are_conditioned_on_the_action():
    torch.manual_seed(0)
    net = rainbow.MaCN(4, rainbow.Args(hidden_size=16), reward_head=True, transition_head=True)
    phi = torch.rand(2, rainbow.FEATURES)
    r0, t0 = net.predict(phi, torch.tensor([0, 0]))
    r1, t1 = net.predict(phi, torch.tensor([1, 1]))
    assert t0.shape == (2, rainbow.FEATURES) and not torch.allclose(r0, r1) and not torch.allclose(t0, t1)
    assert rainbow.MaCN(4, rainbow.Args(hidden_size=16), False, False).predict(phi, torch.tensor([0, 0])) == (None, None)


def test_noise_is_off_in_eval_mode():
    layer = rainbow.NoisyLinear(5, 3, 0.5)
    x = torch.randn(2, 5)
    layer.eval()
    torch.testing.assert_close(layer(x), x @ layer.weight_mu.T + layer.bias_mu)
    layer.train()
    assert not torch.allclose(layer(x), x @ layer.weight_mu.T + layer.bias_mu)


# Pong (an untrained agent loses 21-0 within ~1,000 steps, so evaluations end): random until 100, then
# one gradient step per step, 200 in all (20 windows of 10), and one evaluation episode at the end
SMOKE = ["--env-id", "ALE/Pong-v5", "--total-timesteps", "300", "--learning-starts", "100", "--n-step", "3",
         "--buffer-size", "1000", "--batch-size", "8", "--hidden-size", "32", "--loss-window", "10",
         "--eval-episodes", "1", "--no-cuda"]
KEYS = {"charts/SPS", "charts/gradient_steps_per_second", "losses/qf_loss", "losses/c51_loss", "losses/td_error",
        "charts/xi_q", "charts/beta", "charts/q_estimate", "eval/episodic_return", "charts/clip_fraction",
        "losses/grad_norm_q", "charts/feature_variance"}
MODES = [("uniform", "none"), ("per", "none"), ("uniform", "both"), ("maper", "both"), ("maper", "reward"),
         ("maper", "transition")]


@pytest.mark.parametrize("replay,heads", MODES)
def test_smoke_every_replay_mode_logs_finite_values(tmp_path, replay, heads):
    run_script("maper_rainbow.py", tmp_path, *SMOKE, "--replay", replay, "--model-heads", heads, "--run-name", "smoke",
               "--save-model")
    logged = scalars(tmp_path / "runs" / "smoke")
    wanted, unwanted = expected_keys(KEYS, heads, replay)
    wanted |= {f"losses/grad_norm_{c}" for c, head in (("r", "reward"), ("t", "transition")) if heads in ("both", head)}
    assert wanted <= set(logged), wanted - set(logged)
    assert not unwanted & set(logged)
    assert len(logged["losses/qf_loss"]) == 20 and len(logged["eval/episodic_return"]) == 1
    assert len(logged["losses/grad_norm_q"]) == 20 and min(logged["losses/grad_norm_q"]) > 0
    if replay != "uniform":  # DER's rule: each batch's largest weight is 1
        assert all(0 < w <= 1 for w in logged["charts/is_weight_mean"]) and max(logged["charts/is_weight_mean"]) < 1
    assert -21 <= logged["eval/episodic_return"][0] <= 21  # the game's real score, not clipped returns
    for tag, values in logged.items():
        assert np.all(np.isfinite(values)), tag
    saved = torch.load(tmp_path / "runs" / "smoke" / "maper_rainbow.pt", weights_only=True)
    assert saved["args"]["replay"] == replay and saved["optimizer"]["state"][0]["step"] == 200
    net = rainbow.MaCN(6, rainbow.Args(hidden_size=32), heads in ("both", "reward"), heads in ("both", "transition"))
    net.load_state_dict(saved["q_network"])


def test_clip_fraction_counts_the_clipped_steps(tmp_path):
    # every gradient's norm exceeds 1e-8: the clip fires on every step; with the buffer-wide rule, too
    run_script("maper_rainbow.py", tmp_path, *SMOKE, "--replay", "per", "--model-heads", "none", "--run-name", "clip",
               "--max-grad-norm", "1e-8", "--is-weight-norm", "buffer", "--eval-episodes", "0")
    logged = scalars(tmp_path / "runs" / "clip")
    assert logged["charts/clip_fraction"] == [1.0] * 20


def test_the_loss_scale_cap_follows_the_measured_gradients(tmp_path):
    logged = {}
    for name, cap in (("capped", "--loss-scale-cap"), ("uncapped", "--no-loss-scale-cap")):
        run_script("maper_rainbow.py", tmp_path, *SMOKE, "--replay", "maper", "--run-name", name, cap, "--eval-episodes", "0")
        logged[name] = scalars(tmp_path / "runs" / name)
    capped, uncapped = logged["capped"], logged["uncapped"]
    assert capped["charts/xi_r"][0] == uncapped["charts/xi_r"][0]  # window 0's scales: the same rule
    for c in ("r", "t"):
        first = uncapped[f"charts/xi_{c}"][0]  # a few hundred: Pong's early returns are nearly all zero
        assert all(abs(x / first - 1) < 0.05 for x in uncapped[f"charts/xi_{c}"])  # the rule of docs/decisions.md: fixed, times DWA's factor
        # capped by the measured gradient ratio: well below the window-0 scale (a few units in this run)
        assert all(x < first / 10 for x in capped[f"charts/xi_{c}"][1:])


def test_same_seed_gives_the_same_run(tmp_path):
    logged = []
    for name in ("a", "b"):
        run_script("maper_rainbow.py", tmp_path, *SMOKE, "--total-timesteps", "160", "--run-name", name)
        logged.append(scalars(tmp_path / "runs" / name))
    assert logged[0]["losses/qf_loss"] == logged[1]["losses/qf_loss"]
    assert logged[0]["eval/episodic_return"] == logged[1]["eval/episodic_return"]


@pytest.mark.parametrize("flags,message", [
    (["--env-id", "Pendulum-v1"], "not an Atari game"),
    (["--env-id", "Pong-v4"], "ALE/Pong-v5 or PongNoFrameskip-v4"),
    (["--env-id", "ALE/NoSuchGame-v5"], "unknown Atari id"),
    (["--replay", "maper", "--model-heads", "none"], "needs at least one model head"),
    (["--learning-starts", "3"], "must exceed --n-step"),
    (["--learning-starts", "300"], "no gradient step would run"),
    (["--td-reward", "model", "--model-heads", "transition"], "needs the reward head"),
    (["--reward-error", "paper", "--model-heads", "transition"], "--reward-error paper needs the reward head"),
    (["--v-min", "5", "--v-max", "-5"], "--v-min < --v-max"),
])
def test_bad_input_is_refused_at_start_up(tmp_path, flags, message):
    result = run_script("maper_rainbow.py", tmp_path, *SMOKE, *flags, check=False)
    assert result.returncode != 0 and message in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "runs").exists()


def filled_replay(capacity=200, steps=150, prioritized=True, is_weight_norm="batch", seed=0):
    rng = np.random.default_rng(seed)
    rb = rainbow.FrameReplay(capacity, n_step=3, gamma=0.9, device="cpu", prioritized=prioritized, seed=seed,
                             is_weight_norm=is_weight_norm)
    for t in range(steps):
        end = t % 50 == 49
        rb.add(rng.integers(0, 256, (84, 84), dtype=np.uint8), int(rng.integers(4)), float(rng.choice([0.0, 1.0])),
               False, end, final_frame=rng.integers(0, 256, (84, 84), dtype=np.uint8) if end else None)
    return rb


@pytest.mark.parametrize("norm", ["batch", "buffer"])
def test_frame_replay_importance_weights_by_hand(norm):
    rb = filled_replay(is_weight_norm=norm)
    slots = sampleable(rb)
    rb.update_priorities(slots, np.linspace(0.1, 3.0, len(slots)))
    beta = 0.7
    batch = rb.sample(16, beta)
    p, p_min = rb.tree[batch.slots], min(rb.tree[slots])
    expected = (p / (p.min() if norm == "batch" else p_min)) ** -beta
    np.testing.assert_allclose(batch.weights.numpy(), expected, rtol=1e-6)
    if norm == "batch":
        assert batch.weights.max() == 1.0
    else:
        assert batch.weights.max() < 1.0  # the buffer's smallest priority was not drawn


class ConstantGame(gym.Env):
    """Blank 84x84 frames, reward 1 per step, over after 40 steps; records the actions it gets."""

    observation_space = gym.spaces.Box(0, 255, (84, 84), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def __init__(self):
        self.actions, self.t = [], 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros((84, 84), np.uint8), {}

    def step(self, action):
        self.actions.append(int(action))
        self.t += 1
        return np.zeros((84, 84), np.uint8), 1.0, self.t == 40, False, {}


def test_evaluation_is_ders_protocol():
    torch.manual_seed(0)
    net = rainbow.MaCN(3, rainbow.Args(hidden_size=16), False, False)
    support = torch.linspace(-10, 10, 51)
    net.eval()
    greedy = rainbow.act(net, np.zeros((4, 84, 84), np.uint8), support, "cpu")
    net.train()
    env = ConstantGame()
    # epsilon 0: greedy in the noise-free network, every step
    assert rainbow.evaluate(net, env, 2, 0, support, "cpu", epsilon=0.0) == [40.0, 40.0]
    assert env.actions == [greedy] * 80 and net.training
    # epsilon 1: all random, from the evaluation's own generator: repeatable, and the training RNGs untouched
    states = (random.getstate(), np.random.get_state()[1].copy(), torch.get_rng_state())
    runs = []
    for _ in range(2):
        env.actions = []
        rainbow.evaluate(net, env, 1, 5, support, "cpu", epsilon=1.0)
        runs.append(env.actions)
    assert runs[0] == runs[1] and set(runs[0]) == {0, 1, 2}
    assert random.getstate() == states[0] and np.array_equal(np.random.get_state()[1], states[1])
    assert torch.equal(torch.get_rng_state(), states[2])
    # --eval-max-steps cuts each episode and scores it as it stands, with a line per episode
    lines = []
    assert rainbow.evaluate(net, env, 3, 0, support, "cpu", max_steps=7, log=lines.append) == [7.0] * 3
    assert len(lines) == 3 and "7 steps (cut at --eval-max-steps)" in lines[0]


def reference_forward(net, obs):
    """DER's network written out plainly: the noisy weights composed in every forward, the frames
    scaled in every call."""
    def noisy(layer, x):
        weight = layer.weight_mu + layer.weight_sigma * torch.outer(layer.eps_out, layer.eps_in)
        return F.linear(x, weight, layer.bias_mu + layer.bias_sigma * layer.eps_out)

    conv1, conv2 = net.features[0], net.features[2]  # plain NCHW convolutions, whatever the script's layout
    x = F.relu(F.conv2d(obs.float() / 255.0, conv1.weight.contiguous(), conv1.bias, stride=5))
    phi = F.relu(F.conv2d(x, conv2.weight.contiguous(), conv2.bias, stride=5)).flatten(1)
    value = noisy(net.value[2], F.relu(noisy(net.value[0], phi))).view(-1, 1, net.num_atoms)
    advantage = noisy(net.advantage[2], F.relu(noisy(net.advantage[0], phi))).view(-1, net.num_actions, net.num_atoms)
    return (value + advantage - advantage.mean(1, keepdim=True)).log_softmax(-1), phi


def reference_errors(net, target, batch, support):
    """The three per-sample errors with a C51 projection done atom by atom in Python."""
    log_probs, phi = reference_forward(net, batch.obs)
    log_probs_a = log_probs[range(len(batch.actions)), batch.actions]
    with torch.no_grad():
        next_log_probs, next_phi = reference_forward(net, batch.next_obs)
        next_actions = (next_log_probs.exp() * support).sum(-1).argmax(1)
        next_probs = reference_forward(target, batch.next_obs)[0][range(len(batch.actions)), next_actions].exp()
        v_min, v_max, n = float(support[0]), float(support[-1]), len(support)
        delta = (v_max - v_min) / (n - 1)
        m = torch.zeros_like(next_probs)
        for i in range(len(batch.actions)):
            for j in range(n):
                tz = min(max(float(batch.returns[i] + batch.discounts[i] * support[j]), v_min), v_max)
                b = (tz - v_min) / delta
                lower, upper = int(np.floor(b)), int(np.ceil(b))
                if lower == upper:
                    m[i, lower] += next_probs[i, j]
                else:
                    m[i, lower] += next_probs[i, j] * (upper - b)
                    m[i, upper] += next_probs[i, j] * (b - lower)
    r_hat, phi_hat = net.predict(phi, batch.actions)
    return torch.stack([-(m * log_probs_a).sum(-1), (r_hat - batch.returns).square(),
                        (phi_hat - next_phi).square().mean(1)])


def test_the_fast_step_computes_the_plain_step():
    """The step's losses and gradients equal a plain computation on a fixed batch, and the fused Adam
    step equals torch's plain Adam step."""
    torch.manual_seed(0)
    args = rainbow.Args(hidden_size=32, model_hidden_size=16, v_min=-2.0, v_max=2.0)
    net, target = (rainbow.MaCN(4, args, True, True) for _ in range(2))
    support = torch.linspace(args.v_min, args.v_max, args.num_atoms)
    batch = filled_replay().sample(8, 0.5)
    net.reset_noise()
    target.reset_noise()
    errors, stats = rainbow.losses(net, target, batch, support, "real", args.v_min, args.v_max)
    expected = reference_errors(net, target, batch, support)
    torch.testing.assert_close(errors, expected, rtol=1e-5, atol=1e-6)
    with torch.no_grad():  # the logged mean Q(s, a) and the features' spread: sum of squares / (B - 1)
        log_probs, _ = reference_forward(net, batch.obs)
        q = (log_probs[range(len(batch.actions)), batch.actions].exp() * support).sum(-1).mean()
        next_phi = reference_forward(net, batch.next_obs)[1]
        spread = ((next_phi - next_phi.mean(0)) ** 2).sum(0).div(len(next_phi) - 1).mean()
    torch.testing.assert_close(stats, torch.stack([q, spread]), rtol=1e-5, atol=1e-7)
    grads = []
    for e in (errors, expected):
        net.zero_grad()
        (torch.tensor([1.0, 3.0, 5.0]) * (batch.weights * e).mean(1)).sum().backward()
        grads.append([p.grad.clone() for p in net.parameters()])
    for fast, plain in zip(*grads):
        torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-7)
    plain_net = rainbow.MaCN(4, args, True, True)
    plain_net.load_state_dict(net.state_dict())
    before = [p.detach().clone() for p in net.parameters()]
    fused = rainbow.make_optimizer(net, args)
    plain = torch.optim.Adam(plain_net.parameters(), lr=args.learning_rate, eps=args.adam_eps)
    assert fused.defaults["fused"]
    for _ in range(3):
        for model, optimizer in ((net, fused), (plain_net, plain)):
            for p, g in zip(model.parameters(), grads[0]):
                p.grad = g.clone()
            optimizer.step()
    for a, b in zip(net.parameters(), plain_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-8)
    assert all(not torch.equal(a, b) for a, b in zip(net.parameters(), before))  # the steps did move them


def test_the_linear_model_head_is_the_papers_code_a_linear_map_of_the_feature_alone():
    torch.manual_seed(0)
    args = rainbow.Args(hidden_size=32, model_head="linear")
    net = rainbow.MaCN(4, args, True, True)
    phi = torch.rand(5, rainbow.FEATURES)
    r_hat, phi_hat = net.predict(phi, torch.tensor([0, 1, 2, 3, 0]))
    expected = phi @ net.model.weight.T + net.model.bias  # [R_hat, phi_hat], whatever the action
    torch.testing.assert_close(torch.cat([r_hat[:, None], phi_hat], 1), expected)
    torch.testing.assert_close(net.predict(phi, torch.tensor([3, 3, 3, 3, 3]))[0], r_hat)
    mlp = rainbow.MaCN(4, rainbow.Args(hidden_size=32), True, True)  # our head (docs/decisions.md) does depend on the action
    assert not torch.allclose(mlp.predict(phi, torch.zeros(5, dtype=torch.long))[0],
                              mlp.predict(phi, torch.ones(5, dtype=torch.long))[0])


def test_the_papers_reward_error_sets_each_prediction_against_every_return_of_the_batch():
    """--reward-error paper, by hand: 1/2 sum_j (R_hat_i - G_j)^2 (the paper's code's (B, 1) - (B,)
    broadcast); the C51 and transition rows do not change."""
    torch.manual_seed(0)
    args = rainbow.Args(hidden_size=32, model_head="linear", v_min=-2.0, v_max=2.0)
    net, target = (rainbow.MaCN(4, args, True, True) for _ in range(2))
    with torch.no_grad():  # R_hat = 1 in every state
        net.model.weight[0] = 0.0
        net.model.bias[0] = 1.0
    support = torch.linspace(args.v_min, args.v_max, args.num_atoms)
    batch = filled_replay().sample(3, 0.5)._replace(returns=torch.tensor([0.0, 1.0, 3.0]))
    sample, _ = rainbow.losses(net, target, batch, support, "real", args.v_min, args.v_max)
    paper, _ = rainbow.losses(net, target, batch, support, "real", args.v_min, args.v_max, reward_error="paper")
    torch.testing.assert_close(sample[1], torch.tensor([1.0, 0.0, 4.0]))  # (1 - G_i)^2
    torch.testing.assert_close(paper[1], torch.tensor([2.5, 2.5, 2.5]))  # 1/2 (1 + 0 + 4), whatever i
    torch.testing.assert_close(paper[[0, 2]], sample[[0, 2]])


def test_the_training_loop_uses_the_papers_reward_error(tmp_path):
    # one gradient step, logged as its own window: Pong's first 100 random steps score nothing, so every
    # n-step return is 0 and the paper's error is B/2 = 4 times the per-sample one, on the same first batch
    logged = {}
    for name in ("sample", "paper"):
        run_script("maper_rainbow.py", tmp_path, *SMOKE, "--total-timesteps", "101", "--loss-window", "1",
                   "--eval-episodes", "0", "--replay", "maper", "--reward-error", name, "--run-name", name)
        logged[name] = scalars(tmp_path / "runs" / name)
    first = {name: values["losses/reward_error"] for name, values in logged.items()}
    assert len(first["sample"]) == 1 and first["sample"][0] > 0
    assert first["paper"][0] == pytest.approx(4 * first["sample"][0], rel=1e-4)
