"""The evaluation protocol of the continuous-control scripts (SAC, TD3, MBPO), and its log.

An evaluation is `episodes` episodes of a deterministic policy; episode i starts from reset(seed=seed + i), so
every evaluation of a run sees the same start states. Per episode it records the return, the discounted return
sum_t gamma^t r_t, and the critics' estimate of that at the start, Q(s_0, a_0) (over- or under-estimation,
Figure 1(c); an episode cut by the time limit is discounted as it stands).
"""

import sys
import time

import numpy as np
import torch


def evaluate_policy(policy, q_value, env, episodes: int, seed: int, device, gamma: float) -> dict:
    """`policy(states)` the actions for a batch of states, `q_value(states, actions)` the critics' estimate (the
    min of the twins): both called without gradients. Returns lists of returns, discounted returns, Q estimates."""
    returns, discounted, q_estimates = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        rewards, done = [], False
        while not done:
            with torch.no_grad():
                state = torch.as_tensor(obs, dtype=torch.float32, device=device)[None]
                action = policy(state)
                if not rewards:  # the episode's first state and action
                    q_estimates.append(q_value(state, action).item())
            obs, reward, terminated, truncated, _ = env.step(action[0].cpu().numpy())
            rewards.append(float(reward))
            done = terminated or truncated
        returns.append(sum(rewards))
        discounted.append(float(np.sum(np.array(rewards) * gamma ** np.arange(len(rewards)))))
    return dict(returns=returns, discounted=discounted, q_estimates=q_estimates)


def log_evaluation(writer, evaluation: dict, step: int, started: tuple = None) -> None:
    """The evaluation's means to TensorBoard; with `started` = (time, step) of this process's start, also one line on
    stderr: a run with no terminal (a log file, a cluster job) shows no progress bar, and would print nothing else."""
    writer.add_scalar("eval/episodic_return", np.mean(evaluation["returns"]), step)
    writer.add_scalar("eval/discounted_return", np.mean(evaluation["discounted"]), step)
    writer.add_scalar("eval/q_estimate", np.mean(evaluation["q_estimates"]), step)
    if started is not None:
        elapsed = time.time() - started[0]
        print(f"step {step}: evaluation return {np.mean(evaluation['returns']):.1f}, "
              f"{(step - started[1]) / max(elapsed, 1e-9):.0f} steps/s, {elapsed:.0f} s", file=sys.stderr, flush=True)
