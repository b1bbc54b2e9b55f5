"""Do our TD3 updates and Stable-Baselines3's compute the same thing? From the same weights, on the same batches
and the same target-policy noise, run `--bursts` bursts of 64 gradient steps (critic every step, actor and
targets every second one) in SB3's own `TD3.train` and in ours (maper_td3.py's critic_errors, loss, Adam and
soft_update, in the loop's order), and print how far the weights have moved apart; then evaluate SB3's actor
both ways (maper_td3.py's evaluate, and peer_sb3.py's through SB3's predict) from the same start states. When
both agree, a base-check miss is neither in the update's math nor in the evaluation.

  ../venv-sb3/bin/python benchmarks/peer_step_check.py --env-id HopperBulletEnv-v0 --bursts 4

Runs in the SB3 environment (benchmarks/requirements-sb3.txt). Our side is maper_td3.py's own functions; the
loop's few lines between them (the loss of Eq. (5) with one component, the delayed actor step) are repeated
here and must be kept as the script has them.
"""

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the *BulletEnv-v0 ids)
import torch
from peer_sb3 import evaluate, settings
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import maper_td3  # noqa: E402
from common.buffer import Batch  # noqa: E402


def transitions(env_id: str, n: int, seed: int):
    """n transitions of a uniformly random policy: (obs, actions, rewards, next_obs, terminations)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        out.append((obs, action, reward, next_obs, float(terminated)))
        obs = env.reset()[0] if terminated or truncated else next_obs
    return [torch.as_tensor(np.array(x), dtype=torch.float32) for x in zip(*out)]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="HopperBulletEnv-v0")
    parser.add_argument("--bursts", type=int, default=4, help="bursts of 64 gradient steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=3, help="then both evaluations of SB3's final actor")
    args = parser.parse_args()
    torch.set_num_threads(1)
    kwargs = settings("td3")
    steps, batch_size = kwargs["gradient_steps"], kwargs["batch_size"]
    env = gym.make(args.env_id)
    if not (np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)):
        parser.error(f"{args.env_id}'s actions are not in [-1, 1]: SB3 stores them rescaled, we do not, so the "
                     "critics' inputs would differ (every *BulletEnv-v0 is in [-1, 1])")
    sb3 = TD3("MlpPolicy", env, seed=args.seed, device="cpu", **kwargs)
    sb3.set_logger(configure(None, []))  # train() logs; learn() would have set this up

    # ours, with SB3's initial weights: SB3's mu.{0,2,4} and qf{0,1}.{0,2,4} are our net.{0,2,4}
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    hidden = kwargs["policy_kwargs"]["net_arch"]
    actor, actor_target = (maper_td3.Actor(obs_dim, env.action_space, hidden) for _ in range(2))
    qf1, qf2, qf1_target, qf2_target = (maper_td3.MaCN(obs_dim, action_dim, hidden, False, False) for _ in range(4))
    pairs = [(actor, sb3.actor.mu), (qf1, sb3.critic.qf0), (qf2, sb3.critic.qf1), (actor_target, sb3.actor_target.mu),
             (qf1_target, sb3.critic_target.qf0), (qf2_target, sb3.critic_target.qf1)]
    for ours, theirs in pairs:
        ours.net.load_state_dict(theirs.state_dict())
    q_optimizer = torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], lr=kwargs["learning_rate"], fused=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=kwargs["learning_rate"], fused=True)
    online_params = [*actor.parameters(), *qf1.parameters(), *qf2.parameters()]
    target_params = [*actor_target.parameters(), *qf1_target.parameters(), *qf2_target.parameters()]

    # the same batches for both: drawn here once, handed to SB3 through its buffer's `sample`
    obs, actions, rewards, next_obs, terms = transitions(args.env_id, 5_000, args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    indices = [torch.randint(len(obs), (batch_size,), generator=generator) for _ in range(args.bursts * steps)]
    queue = iter(indices)

    def sample(*_, **__):
        i = next(queue)
        return ReplayBufferSamples(obs[i], actions[i], next_obs[i], terms[i, None], rewards[i, None])

    sb3.replay_buffer.sample = sample
    updates = 0
    print(f"TD3 on {args.env_id}: max |ours - SB3| over each network's weights, after each burst of {steps} steps")
    for burst in range(args.bursts):
        noise_seed = 1_000 + burst
        torch.manual_seed(noise_seed)  # the target-policy noise: one normal draw per step on both sides
        sb3.train(gradient_steps=steps, batch_size=batch_size)
        torch.manual_seed(noise_seed)
        for i in indices[burst * steps:(burst + 1) * steps]:
            batch = Batch(obs[i], actions[i], rewards[i], next_obs[i], terms[i], torch.ones(batch_size), i)
            _, squared, _ = maper_td3.critic_errors(qf1, qf2, qf1_target, qf2_target, actor_target, batch,
                                                    kwargs["gamma"], "real", kwargs["target_policy_noise"],
                                                    kwargs["target_noise_clip"])
            qf_loss = (batch.weights * squared).mean(2).sum(1).sum()  # Eq. (5) with the Q component alone, xi = 1
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            updates += 1
            if updates % kwargs["policy_delay"] == 0:
                actor_loss = -(batch.weights * qf1(batch.obs, actor(batch.obs), q_only=True)[0]).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                maper_td3.soft_update(target_params, online_params, kwargs["tau"])
        gaps = [max((a - b).abs().max().item() for a, b in zip(ours.net.parameters(), theirs.parameters()))
                for ours, theirs in pairs]
        scale = max(p.abs().max().item() for p in sb3.critic.parameters())
        print(f"burst {burst + 1}: actor {gaps[0]:.1e}, critics {gaps[1]:.1e} {gaps[2]:.1e}, targets "
              f"{gaps[3]:.1e} {gaps[4]:.1e} {gaps[5]:.1e} (largest critic weight {scale:.2f})")

    # the evaluation: SB3's actor evaluated by peer_sb3.py (SB3's predict) and, its weights in ours, by maper_td3.py
    actor.net.load_state_dict(sb3.actor.mu.state_dict())
    eval_env = gym.make(args.env_id)
    ours = maper_td3.evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, 10_000, "cpu", kwargs["gamma"])["returns"]
    theirs = evaluate(sb3, eval_env, args.eval_episodes, 10_000)
    print(f"evaluation of SB3's actor, {args.eval_episodes} episodes from reset(seed=10,000 + i): by maper_td3.py "
          f"{np.mean(ours):.4f}, by peer_sb3.py (SB3's predict) {theirs:.4f}")


if __name__ == "__main__":
    main()
