"""The score of a uniformly random policy per env: the "random" end of the normalised scores,
(score - random) / (reference - random), that aggregate.py computes for continuous control.

  python benchmarks/diagnostics/random_policy.py --env-ids HopperBulletEnv-v0 HalfCheetahBulletEnv-v0 --episodes 100 \
      --out benchmarks/results/cc150k/random.json

Episode i starts from reset(seed=seed + i); each action is drawn from the action space, seeded with `seed`.
Writes {env_id: {"mean": ..., "std": ..., "episodes": n, "seed": seed}} (merged into an existing --out).
"""

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the *BulletEnv-v0 ids)


def random_returns(env_id: str, episodes: int, seed: int) -> list:
    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = []
    for i in range(episodes):
        env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-ids", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="a JSON file to merge the scores into")
    args = parser.parse_args()
    scores = json.loads(args.out.read_text()) if args.out and args.out.exists() else {}
    for env_id in args.env_ids:
        returns = random_returns(env_id, args.episodes, args.seed)
        scores[env_id] = dict(mean=float(np.mean(returns)), std=float(np.std(returns)), episodes=args.episodes,
                              seed=args.seed)
        print(f"{env_id}: {np.mean(returns):.1f} ± {np.std(returns):.1f} over {args.episodes} episodes", flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(scores, indent=1) + "\n")


if __name__ == "__main__":
    main()
