"""Tests that watch the SAC and TD3 training loops use PER, MaPER, the loss weights and the targets as
the paper says. Each script runs in this process with a recording replay buffer and recording loss
weights; at every `sample` the recorder computes, with the script's own functions and the networks as
they are, what the next gradient step must do (the random state is put back, so the script then draws
exactly what the recorder drew), and checks it when the loop hands back priorities and losses."""

import sys

import numpy as np
import pytest
import torch

import common
from helpers import SMOKE, SMOKE_GRADIENT_STEPS, SMOKE_WINDOWS, run_in_process, scalars
from test_mbpo import SMOKE as MBPO_SMOKE

TOLERANCE = dict(rtol=1e-6, atol=1e-7)


def errors_now(script: str, ns: dict, batch, bonus=None):
    """delta_q (2, B) and the squared errors (K, 2, B) the script's critic_errors gives on `batch` now
    (SAC: with the reward-shaping `bonus` in the target)."""
    args = ns["args"]
    with torch.no_grad():
        if script == "maper_sac.py":
            alpha = ns["agent"].log_alpha.exp().detach()
            delta_q, squared, _ = ns["critic_errors"](ns["qf1"], ns["qf2"], ns["agent"].qf1_target, ns["agent"].qf2_target, ns["actor"],
                                                      alpha, batch, args.gamma, args.td_reward, bonus)
        else:
            delta_q, squared, _ = ns["critic_errors"](ns["qf1"], ns["qf2"], ns["agent"].qf1_target, ns["agent"].qf2_target,
                                                      ns["agent"].actor_target, batch, args.gamma, args.td_reward,
                                                      args.policy_noise, args.noise_clip)
    return delta_q, squared


def online_params(agent) -> list:
    """The parameters whose targets the script's soft update moves (TD3: the actor's too), in its order."""
    actor = [*agent.actor.parameters()] if hasattr(agent, "actor_target") else []
    return [*actor, *agent.qf1.parameters(), *agent.qf2.parameters()]


def target_params(agent) -> list:
    actor = [*agent.actor_target.parameters()] if hasattr(agent, "actor_target") else []
    return [*actor, *agent.qf1_target.parameters(), *agent.qf2_target.parameters()]


class Recorder:
    """What the loop did at each gradient step, and what it should have done."""

    def __init__(self, script: str, weight_factor: float = 1.0):
        self.script, self.weight_factor = script, weight_factor
        self.steps = []  # one dict per sample() call
        self.gradients = []  # per optimizer step: the gradients it applied
        self.priority_updates = self.loss_additions = 0

    def on_sample(self, rb, batch):
        ns = sys.modules["__main__"].__dict__  # the script's globals, as the loop left them
        if rb is not ns["rb"]:  # LfIW's fast buffer
            return
        bonus, shaper = None, None
        if getattr(ns["args"], "reward_shaping", "none") != "none":  # the bonus as the shaping networks give it now
            bonus = ns["shaping_bonus"].shaper.bonus(batch.obs, batch.actions, batch.next_obs, ns["global_step"])
            shaper = [p.detach().clone() for p in ns["shaping_bonus"].shaper.parameters()]
            if self.steps:  # trained once per critic update
                assert not all(torch.equal(a, b) for a, b in zip(self.steps[-1]["shaper"], shaper))
        rng = torch.get_rng_state()
        delta_q, squared = errors_now(self.script, ns, batch, bonus)
        torch.set_rng_state(rng)  # the script's own critic_errors draws the same noise next
        weights = batch.weights
        if ns["args"].replay == "lfiw":  # LfIW's weights from the ratio network as it is before its step
            with torch.no_grad():
                ratio_net = ns["lfiw_sampler"].ratio_net
                weights = common.lfiw.weights(ratio_net(batch.obs, batch.actions), ns["args"].lfiw_temperature)
            ratio_params = [p.detach().clone() for p in ns["lfiw_sampler"].ratio_net.parameters()]
            if self.steps:  # trained once per critic update
                assert not all(torch.equal(a, b) for a, b in zip(self.steps[-1]["ratio"], ratio_params))
        self.separate_model = ns["qf1"].model is not None
        step = dict(batch=batch, weights=weights, bonus=bonus, shaper=shaper, delta_q=delta_q, squared=squared, xi=ns["xi"].clone(),
                    ratio=ratio_params if ns["args"].replay == "lfiw" else None,
                    online=[p.detach().clone() for p in online_params(ns["agent"])],
                    target=[p.detach().clone() for p in target_params(ns["agent"])],
                    actor=[p.detach().clone() for p in ns["actor"].parameters()], critic_updates=ns["critic_updates"])
        if self.steps:
            self.check_target_update(self.steps[-1], step, ns)
        self.steps.append(step)

    def check_target_update(self, before, now, ns):
        """Between two samples: one gradient step, then (TD3: on policy steps only) theta' += tau (theta - theta')."""
        args = ns["args"]
        policy_step = self.script == "maper_sac.py" or (before["critic_updates"] + 1) % args.policy_frequency == 0
        for old_target, new_target, online in zip(before["target"], now["target"], now["online"]):
            expected = old_target + args.tau * (online - old_target) if policy_step else old_target
            torch.testing.assert_close(new_target, expected, **TOLERANCE)
        if self.script == "maper_td3.py" and not policy_step:  # the actor moves only on policy steps
            for old, new in zip(before["actor"], now["actor"]):
                assert torch.equal(old, new)

    def on_priorities(self, rb, indices, sigma):
        ns, step = sys.modules["__main__"].__dict__, self.steps[-1]
        np.testing.assert_array_equal(indices, step["batch"].indices)  # the sampled slots
        expected = ns["priorities"](step["delta_q"], step["squared"], step["xi"], ns["args"].replay,
                                    ns["args"].per_priority)
        torch.testing.assert_close(sigma, expected, **TOLERANCE)
        self.priority_updates += 1

    def after_priorities(self, rb, indices, sigma):
        leaves = rb.tree[indices]
        expected = (sigma.detach().cpu().numpy().astype(np.float64) + rb.eps) ** rb.alpha
        last = {i: k for k, i in enumerate(indices)}  # a slot sampled twice keeps its last priority
        np.testing.assert_allclose(leaves, [expected[last[i]] for i in indices], rtol=1e-12)

    def on_losses(self, losses):
        step = self.steps[-1]
        # L_k = sum over the twins of E_batch[w * err_k^2]: weighted by w, not by xi
        expected = (step["weights"] * step["squared"]).mean(2).sum(1)
        torch.testing.assert_close(losses, expected, **TOLERANCE)
        self.loss_additions += 1


def recording_loss_weights(recorder):
    """DynamicLossWeights that show the recorder every step's losses before adding them."""
    class RecordingLossWeights(common.DynamicLossWeights):
        def add(self, losses):
            recorder.on_losses(losses)
            super().add(losses)

    return RecordingLossWeights


def install(monkeypatch, recorder: Recorder, record_gradients=False):
    class RecordingBuffer(common.ReplayBuffer):
        def sample(self, batch_size, beta=1.0):
            batch = super().sample(batch_size, beta)
            batch = batch._replace(weights=batch.weights * recorder.weight_factor)
            recorder.on_sample(self, batch)
            return batch

        def update_priorities(self, indices, sigma):
            recorder.on_priorities(self, indices, sigma)
            super().update_priorities(indices, sigma)
            recorder.after_priorities(self, indices, sigma)

    monkeypatch.setattr(common, "ReplayBuffer", RecordingBuffer)
    monkeypatch.setattr(common, "DynamicLossWeights", recording_loss_weights(recorder))
    if record_gradients:
        step = torch.optim.Adam.step

        def recording_step(self, *a, **kw):
            recorder.gradients.append([p.grad.clone() for group in self.param_groups for p in group["params"]])
            return step(self, *a, **kw)

        monkeypatch.setattr(torch.optim.Adam, "step", recording_step)


SCRIPTS = ["maper_sac.py", "maper_td3.py"]


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("heads", ["none", "both"])
def test_lfiw_weights_the_critic_by_the_ratio_network_before_its_step(tmp_path, monkeypatch, script, heads):
    """--replay lfiw: uniform batches, the critic's squared errors weighted by LfIW's weights taken before
    the estimator's step, the estimator trained at every critic update, and no priorities."""
    recorder = Recorder(script)
    install(monkeypatch, recorder)
    run_in_process(script, tmp_path, *SMOKE, "--replay", "lfiw", "--model-heads", heads, "--lfiw-fast-size", "100",
                   "--run-name", "lfiw")
    assert recorder.loss_additions == len(recorder.steps) == SMOKE_GRADIENT_STEPS and recorder.priority_updates == 0
    assert all(not torch.equal(step["weights"], step["batch"].weights) for step in recorder.steps)
    logged = scalars(tmp_path / "runs" / "lfiw")
    assert len(logged["losses/lfiw_loss"]) == SMOKE_WINDOWS and "charts/is_weight_mean" not in logged


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("replay,heads,sharing,priority", [("per", "none", "shared", "abs"),
                                                           ("per", "none", "shared", "squared"),
                                                           ("maper", "both", "shared", "abs"),
                                                           ("maper", "both", "separate", "abs")])  # separate: Fig. 4(c)
def test_every_gradient_step_stores_the_scripts_priorities_and_feeds_the_loss_weights(tmp_path, monkeypatch, script,
                                                                                      replay, heads, sharing, priority):
    recorder = Recorder(script)
    install(monkeypatch, recorder)
    run_in_process(script, tmp_path, *SMOKE, "--replay", replay, "--model-heads", heads, "--model-sharing", sharing,
                   "--per-priority", priority, "--eval-episodes", "0", "--run-name", "r")
    assert recorder.separate_model == (sharing == "separate")
    steps = 160  # SMOKE: 20 gradient steps at each of 8 bursts
    assert len(recorder.steps) == recorder.priority_updates == recorder.loss_additions == steps
    if heads == "both":  # the scales are on from window 1: a xi-weighted loss would not pass on_losses
        assert not torch.allclose(recorder.steps[-1]["xi"], torch.ones(3))


@pytest.mark.parametrize("shaping", ["ce", "ie"])
def test_reward_shaping_adds_its_bonus_to_the_td_target_and_trains_apart(tmp_path, monkeypatch, shaping):
    """SAC --reward-shaping: every step's priorities and losses are those of critic_errors with the
    shaping networks' bonus (taken before their step) in the target, and the networks train every step."""
    recorder = Recorder("maper_sac.py")
    install(monkeypatch, recorder)
    run_in_process("maper_sac.py", tmp_path, *SMOKE, "--env-id", "SparsePendulum-v1", "--reward-shaping", shaping,
                   "--eval-episodes", "0", "--run-name", "r")
    assert len(recorder.steps) == recorder.priority_updates == recorder.loss_additions == SMOKE_GRADIENT_STEPS
    assert all(step["bonus"].abs().sum() > 0 for step in recorder.steps)
    assert len(scalars(tmp_path / "runs" / "r")["charts/shaping_bonus"]) == SMOKE_WINDOWS


@pytest.mark.parametrize("script", SCRIPTS)
def test_the_losses_are_importance_weighted(tmp_path, monkeypatch, script):
    """Doubling every importance weight doubles the first step's gradients of the critics, the actor and
    (SAC) the temperature: each loss is a w-weighted mean."""
    gradients = []
    for factor in (1.0, 2.0):
        recorder = Recorder(script, weight_factor=factor)
        install(monkeypatch, recorder, record_gradients=True)
        # one gradient step, at step 250; TD3 updates its actor at that step too
        run_in_process(script, tmp_path, *SMOKE, "--replay", "maper", "--total-timesteps", "250", "--gradient-steps", "1",
                       *(["--policy-frequency", "1"] if script == "maper_td3.py" else []), "--eval-episodes", "0",
                       "--run-name", f"w{factor}")
        monkeypatch.undo()
        gradients.append(recorder.gradients)
    assert len(gradients[0]) == len(gradients[1]) == (3 if script == "maper_sac.py" else 2)  # critics, actor, (alpha)
    for plain, doubled in zip(*gradients):
        for g, g2 in zip(plain, doubled):
            torch.testing.assert_close(g2, 2 * g, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("script", SCRIPTS)
def test_the_logged_beta_rises_linearly_to_one(tmp_path, script):
    run_in_process(script, tmp_path, *SMOKE, "--replay", "per", "--model-heads", "none", "--per-beta", "0.3",
                   "--eval-episodes", "0", "--run-name", "b")
    events = scalars(tmp_path / "runs" / "b", with_steps=True)["charts/beta"]
    assert len(events) == 16
    for step, beta in events:  # beta_0 + (1 - beta_0) * step / T, at the burst's step
        assert beta == pytest.approx(0.3 + 0.7 * step / 600, rel=1e-6)


# ---------------------------------------------------------------- Rainbow
class RainbowRecorder:
    """Rainbow's loop, watched at the gradient clip (after backward, before the step: the networks are
    still those the batch's errors came from) and at the sum tree, which the script's own replay uses."""

    def __init__(self, weight_factor: float = 1.0):
        self.weight_factor, self.expected, self.gradients = weight_factor, None, []
        self.priority_updates = self.loss_additions = 0

    def on_clip(self, parameters):
        ns = sys.modules["__main__"].__dict__
        args = ns["args"]
        with torch.no_grad():
            errors, _ = ns["losses"](ns["q_network"], ns["target_network"], ns["batch"], ns["support"], args.td_reward,
                                     args.v_min, args.v_max)
        self.expected = dict(errors=errors, xi=ns["xi"].clone(), batch=ns["batch"])
        self.gradients.append([p.grad.clone() for p in ns["q_network"].parameters() if p.grad is not None])

    def on_tree_update(self, tree, indices, values):
        ns = sys.modules["__main__"].__dict__
        if self.expected is None or not np.array_equal(indices, self.expected["batch"].slots):
            return  # a write or a completed window, not a priority update
        args, expected = ns["args"], self.expected
        sigma = ns["priorities"](expected["errors"], expected["xi"], args.replay).numpy().astype(np.float64)
        np.testing.assert_allclose(values, (sigma + args.per_eps) ** args.per_alpha, rtol=1e-6)
        self.priority_updates += 1

    def on_losses(self, losses):
        expected = self.expected
        torch.testing.assert_close(losses, (expected["batch"].weights * expected["errors"]).mean(1), **TOLERANCE)
        self.loss_additions += 1
        self.expected = None  # the step is over


def install_rainbow(monkeypatch, recorder: RainbowRecorder):
    class RecordingTree(common.SumTree):
        def update(self, indices, priorities):
            recorder.on_tree_update(self, np.asarray(indices), np.asarray(priorities, dtype=np.float64))
            super().update(indices, priorities)

    clip = torch.nn.utils.clip_grad_norm_

    def recording_clip(parameters, *a, **kw):
        parameters = list(parameters)
        recorder.on_clip(parameters)
        return clip(parameters, *a, **kw)

    importance_weights = common.importance_weights
    monkeypatch.setattr(common, "SumTree", RecordingTree)
    monkeypatch.setattr(common, "DynamicLossWeights", recording_loss_weights(recorder))
    monkeypatch.setattr(common, "importance_weights", lambda *a: recorder.weight_factor * importance_weights(*a))
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", recording_clip)


RAINBOW = ["--env-id", "ALE/Pong-v5", "--total-timesteps", "300", "--learning-starts", "100", "--n-step", "3",
           "--buffer-size", "1000", "--batch-size", "8", "--hidden-size", "32", "--loss-window", "10",
           "--eval-episodes", "0", "--no-cuda", "--run-name", "r"]


@pytest.mark.parametrize("replay,heads", [("per", "none"), ("maper", "both")])
def test_rainbow_stores_the_scripts_priorities_and_feeds_the_loss_weights(tmp_path, monkeypatch, replay, heads):
    recorder = RainbowRecorder()
    install_rainbow(monkeypatch, recorder)
    run_in_process("maper_rainbow.py", tmp_path, *RAINBOW, "--replay", replay, "--model-heads", heads)
    assert recorder.priority_updates == recorder.loss_additions == 200  # one per step from 101 to 300
    events = scalars(tmp_path / "runs" / "r", with_steps=True)["charts/beta"]
    assert len(events) == 20 and all(beta == pytest.approx(0.4 + 0.6 * step / 300, rel=1e-6) for step, beta in events)


def test_rainbows_losses_are_importance_weighted(tmp_path, monkeypatch):
    """Doubling the importance weights doubles the first step's gradients (before the clip)."""
    gradients = []
    for factor in (1.0, 2.0):
        recorder = RainbowRecorder(weight_factor=factor)
        install_rainbow(monkeypatch, recorder)
        run_in_process("maper_rainbow.py", tmp_path, *RAINBOW, "--total-timesteps", "101", "--run-name", f"w{factor}")
        monkeypatch.undo()
        gradients.append(recorder.gradients)
    assert len(gradients[0]) == len(gradients[1]) == 1
    for g, g2 in zip(gradients[0][0], gradients[1][0]):
        torch.testing.assert_close(g2, 2 * g, rtol=1e-5, atol=1e-8)


# ---------------------------------------------------------------- MBPO
class MBPORecorder:
    """MBPO's loop samples each batch from two pools, so it is watched at the critics' optimizer step
    (the networks still those the batch's errors came from), with the random state of the moment the
    batch was drawn put back for the recomputation."""

    def __init__(self, weight_factor: float = 1.0):
        self.weight_factor, self.rng, self.expected, self.previous, self.gradients = weight_factor, None, None, None, []
        self.priority_updates = self.loss_additions = 0

    def on_critic_step(self, optimizer):
        ns = sys.modules["__main__"].__dict__
        args, now = ns["args"], torch.get_rng_state()
        torch.set_rng_state(self.rng)  # as it was when the loop computed its errors
        with torch.no_grad():
            alpha = ns["agent"].log_alpha.exp().detach()
            delta_q, squared, _ = ns["critic_errors"](ns["qf1"], ns["qf2"], ns["agent"].qf1_target, ns["agent"].qf2_target, ns["actor"],
                                                      alpha, ns["batch"], args.gamma, args.td_reward)
        torch.set_rng_state(now)
        step = dict(batch=ns["batch"], delta_q=delta_q, squared=squared, xi=ns["xi"].clone(), n_real=ns["n_real"],
                    online=[p.detach().clone() for p in online_params(ns["agent"])],
                    target=[p.detach().clone() for p in target_params(ns["agent"])])
        if self.previous is not None:  # theta' += tau (theta - theta') after every step
            for old_target, new_target, online in zip(self.previous["target"], step["target"], step["online"]):
                torch.testing.assert_close(new_target, old_target + args.tau * (online - old_target), **TOLERANCE)
        self.expected = self.previous = step

    def on_priorities(self, pool_name, indices, sigma):
        ns, step = sys.modules["__main__"].__dict__, self.expected
        expected = ns["priorities"](step["delta_q"], step["squared"], step["xi"], ns["args"].replay,
                                    ns["args"].per_priority).numpy()
        part = slice(0, step["n_real"]) if pool_name == "real" else slice(step["n_real"], None)
        np.testing.assert_array_equal(indices, step["batch"].indices[part])  # each pool gets its own slots back
        np.testing.assert_allclose(sigma, expected[part], rtol=1e-6)
        self.priority_updates += 1

    def on_losses(self, losses):
        step = self.expected
        torch.testing.assert_close(losses, (step["batch"].weights * step["squared"]).mean(2).sum(1), **TOLERANCE)
        self.loss_additions += 1


def install_mbpo(monkeypatch, recorder: MBPORecorder):
    class RecordingBuffer(common.ReplayBuffer):
        def sample(self, batch_size, beta=1.0):
            batch = super().sample(batch_size, beta)
            recorder.rng = torch.get_rng_state()  # the model pool is sampled last, just before the errors
            return batch._replace(weights=batch.weights * recorder.weight_factor)

        def update_priorities(self, indices, sigma):
            recorder.on_priorities("real" if self is sys.modules["__main__"].__dict__["rb"] else "model", indices, sigma)
            super().update_priorities(indices, sigma)

    adam_step = torch.optim.Adam.step

    def recording_step(self, *a, **kw):
        agent = sys.modules["__main__"].__dict__.get("agent")
        if agent and self is agent.q_optimizer:
            recorder.on_critic_step(self)
        if agent and self in (agent.q_optimizer, agent.actor_optimizer, agent.alpha_optimizer):
            recorder.gradients.append([p.grad.clone() for group in self.param_groups for p in group["params"]])
        return adam_step(self, *a, **kw)

    monkeypatch.setattr(common, "ReplayBuffer", RecordingBuffer)
    monkeypatch.setattr(common, "DynamicLossWeights", recording_loss_weights(recorder))
    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)


@pytest.mark.parametrize("replay,heads,priority", [("per", "none", "abs"), ("per", "none", "squared"),
                                                  ("maper", "both", "abs")])
def test_mbpo_stores_the_scripts_priorities_in_each_pool_and_feeds_the_loss_weights(tmp_path, monkeypatch, replay,
                                                                                    heads, priority):
    recorder = MBPORecorder()
    install_mbpo(monkeypatch, recorder)
    run_in_process("maper_mbpo.py", tmp_path, *MBPO_SMOKE, "--replay", replay, "--model-heads", heads, "--per-beta",
                   "0.4", "--per-priority", priority, "--eval-episodes", "0", "--run-name", "m")
    assert recorder.loss_additions == 800 and recorder.priority_updates == 2 * 800  # both pools at every step
    events = scalars(tmp_path / "runs" / "m", with_steps=True)["charts/beta"]
    assert len(events) == 80 and all(beta == pytest.approx(0.4 + 0.6 * step / 600, rel=1e-6) for step, beta in events)
    if heads == "both":
        assert not torch.allclose(recorder.expected["xi"], torch.ones(3))


def test_mbpos_losses_are_importance_weighted(tmp_path, monkeypatch):
    gradients = []
    for factor in (1.0, 2.0):
        recorder = MBPORecorder(weight_factor=factor)
        install_mbpo(monkeypatch, recorder)
        run_in_process("maper_mbpo.py", tmp_path, *MBPO_SMOKE, "--total-timesteps", "201", "--updates-per-step", "1",
                       "--eval-episodes", "0", "--run-name", f"w{factor}")
        monkeypatch.undo()
        gradients.append(recorder.gradients)
    assert len(gradients[0]) == len(gradients[1]) == 3  # one step: critics, actor, temperature
    for plain, doubled in zip(*gradients):
        for g, g2 in zip(plain, doubled):
            torch.testing.assert_close(g2, 2 * g, rtol=1e-5, atol=1e-8)
