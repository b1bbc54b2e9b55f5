"""Evaluate a maper_sac.py or maper_td3.py checkpoint again, episode by episode: the records and TensorBoard keep
only the mean of an evaluation's episodes, and a low mean can be every episode failing (the policy collapsed) or a
few falls among good ones.

  python benchmarks/evaluate_checkpoint.py benchmarks/results/cc150k/td3_hopper/runs/*/maper_td3.pt

Each checkpoint is evaluated as its run evaluates (the script's own `evaluate`, its run's seed + 10,000 as the
first start state, as many deterministic episodes as its run's evaluations had unless --episodes says), so a checkpoint saved at an evaluation step gives that
evaluation's mean again, to the digit. Prints one line per checkpoint: its step, the mean, and every episode's
return.
"""

import argparse
import importlib
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

SCRIPTS = {"maper_sac.py": "maper_sac", "maper_td3.py": "maper_td3"}


def evaluate_checkpoint(path: str, episodes: int | None = None) -> dict:
    """`episodes` deterministic episodes (default: as many as the run's own evaluations, its --eval-episodes)."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("script") not in SCRIPTS:
        raise SystemExit(f"evaluate_checkpoint.py: {path} is not a checkpoint of {' or '.join(SCRIPTS)}")
    script, args = importlib.import_module(SCRIPTS[state["script"]]), state["args"]
    episodes = episodes or args.get("eval_episodes") or 10  # a run that never evaluated: 10
    env = script.make_env(args["env_id"])()
    obs_dim, action_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    heads = dict(reward_head=args["model_heads"] in ("both", "reward"),
                 transition_head=args["model_heads"] in ("both", "transition"),
                 separate=args["model_sharing"] == "separate")
    actor = script.Actor(obs_dim, env.action_space, args["hidden_sizes"])
    qf1, qf2 = (script.MaCN(obs_dim, action_dim, args["hidden_sizes"], **heads) for _ in range(2))
    for name, module in dict(actor=actor, qf1=qf1, qf2=qf2).items():
        module.load_state_dict(state[name])
    evaluation = script.evaluate(actor, qf1, qf2, env, episodes, args["seed"] + 10_000, "cpu", args["gamma"])
    env.close()
    return dict(step=state["global_step"], **evaluation)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per checkpoint; default: the run's own --eval-episodes (10 if it had none)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for path in args.checkpoints:
        result = evaluate_checkpoint(path, args.episodes)
        print(f"{path}: step {result['step']}, mean {np.mean(result['returns']):.1f}, episodes "
              + " ".join(f"{r:.0f}" for r in result["returns"]))


if __name__ == "__main__":
    main()
