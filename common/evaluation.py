"""The evaluation protocol of the continuous-control scripts (SAC, TD3, MBPO), its log, and every script's video of it.

An evaluation is `episodes` episodes of a deterministic policy; episode i starts from reset(seed=seed + i), so
every evaluation of a run sees the same start states. Per episode it records the return, the discounted return
sum_t gamma^t r_t, and the critics' estimate of that at the start, Q(s_0, a_0) (over- or under-estimation,
Figure 1(c); an episode cut by the time limit is discounted as it stands). For a locomotion task it also records
the episode's length and how far the body moved forward (its x position at the end minus at the start): a hopper
that stands still for 1,000 steps collects the alive bonus and scores ~1,000 without moving, which the return
alone does not show.
"""

import sys
import time

import gymnasium as gym
import numpy as np
import torch


def x_position(env, info: dict):
    """The body's forward (x) position where the env reports it, else None: MuJoCo's locomotion tasks put it in
    `info["x_position"]` (Hopper-v5, Walker2d-v5, HalfCheetah-v5, Ant-v5, Humanoid-v5), PyBullet's walkers keep it
    on their robot (`robot.body_real_xyz`: the torso's position, which their progress reward is measured on)."""
    if "x_position" in info:
        return float(info["x_position"])
    robot = getattr(env.unwrapped, "robot", None)
    xyz = getattr(robot, "body_real_xyz", None)
    return float(xyz[0]) if xyz is not None else None


def evaluate_policy(policy, q_value, env, episodes: int, seed: int, device, gamma: float) -> dict:
    """`policy(states)` the actions for a batch of states, `q_value(states, actions)` the critics' estimate (the
    min of the twins): both called without gradients. Returns lists of returns, discounted returns, Q estimates,
    episode lengths and forward distances (the last empty when the env reports no x position)."""
    returns, discounted, q_estimates, lengths, forward = [], [], [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        x_start, rewards, done = x_position(env, info), [], False
        while not done:
            with torch.no_grad():
                state = torch.as_tensor(obs, dtype=torch.float32, device=device)[None]
                action = policy(state)
                if not rewards:  # the episode's first state and action
                    q_estimates.append(q_value(state, action).item())
            obs, reward, terminated, truncated, info = env.step(action[0].cpu().numpy())
            rewards.append(float(reward))
            done = terminated or truncated
        x_end = x_position(env, info)
        if x_start is not None and x_end is not None:
            forward.append(x_end - x_start)
        returns.append(sum(rewards))
        lengths.append(len(rewards))
        discounted.append(float(np.sum(np.array(rewards) * gamma ** np.arange(len(rewards)))))
    return dict(returns=returns, discounted=discounted, q_estimates=q_estimates, lengths=lengths, forward=forward)


def log_evaluation(writer, evaluation: dict, step: int, started: tuple = None) -> None:
    """The evaluation's means to TensorBoard; with `started` = (time, step) of this process's start, also one line on
    stderr: a run with no terminal (a log file, a cluster job) shows no progress bar, and would print nothing else."""
    writer.add_scalar("eval/episodic_return", np.mean(evaluation["returns"]), step)
    writer.add_scalar("eval/discounted_return", np.mean(evaluation["discounted"]), step)
    writer.add_scalar("eval/q_estimate", np.mean(evaluation["q_estimates"]), step)
    writer.add_scalar("eval/episode_length", np.mean(evaluation["lengths"]), step)
    moved = ""
    if evaluation["forward"]:
        writer.add_scalar("eval/forward_distance", np.mean(evaluation["forward"]), step)
        moved = f", forward {np.mean(evaluation['forward']):.2f}"
    if started is not None:
        elapsed = time.time() - started[0]
        print(f"step {step}: evaluation return {np.mean(evaluation['returns']):.1f}, "
              f"length {np.mean(evaluation['lengths']):.0f}{moved}, "
              f"{(step - started[1]) / max(elapsed, 1e-9):.0f} steps/s, {elapsed:.0f} s", file=sys.stderr, flush=True)


def record_video(env, env_id: str, folder: str, episodes: int, seed: int, script: str):
    """--capture-video: `env` (made with render_mode="rgb_array") recording the first episode of every evaluation of
    `episodes` episodes into `folder`. Tried first, before anything is written: an env that cannot render frames here
    stops the run with one line."""
    try:
        env.reset(seed=seed)
        env.render()
    except Exception as e:
        raise SystemExit(f"{script}: error: --capture-video: {env_id} cannot render frames here "
                         f"({type(e).__name__}: {e})") from None
    return gym.wrappers.RecordVideo(env, folder, episode_trigger=lambda episode: episode % max(1, episodes) == 0)
