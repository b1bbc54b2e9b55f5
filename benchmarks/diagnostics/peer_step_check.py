"""Do our SAC and TD3 updates and Stable-Baselines3's compute the same thing? From the same weights, on the same
batches and the same random draws, run `--bursts` bursts of 64 gradient steps in SB3's own `TD3.train` or
`SAC.train` and in ours (maper_td3.py's or maper_sac.py's critic_errors, Actor, soft_update and the loop's
losses and fused Adam, in the loop's order), and print how far the weights have moved apart; then evaluate SB3's
actor both ways (our script's evaluate, and peer_sb3.py's through SB3's predict) from the same start states.
When both agree, a base-check miss is neither in the update's math nor in the evaluation.

  ../venv-sb3/bin/python benchmarks/diagnostics/peer_step_check.py --algo td3 --env-id HopperBulletEnv-v0 --bursts 4
  ../venv-sb3/bin/python benchmarks/diagnostics/peer_step_check.py --algo sac --env-id HopperBulletEnv-v0 --bursts 4
  ../venv-sb3/bin/python benchmarks/diagnostics/peer_step_check.py --algo sac --bursts 4 --double --sb3-losses

TD3: critic every step, actor and targets every second one, the same target-policy noise. SAC: SB3's actor is
given our log-std (tanh of the layer's output rescaled into [-5, 2], where SB3 takes the output itself, clipped
to [-20, 2]: two functions of the same weights), so that the two policies are one function, and both sides get
the same normal draws for the action at s and at s' (SB3 draws them in the other order). Two differences are left, in the losses: SB3's
critic loss is half the sum of the twins' mean squared errors, ours the sum (the same under Adam but for its
eps), and SB3's temperature loss (SAC's authors') is -log(alpha) * (log pi + target), ours CleanRL's
-alpha * (log pi + target), gradients a factor alpha apart. --sb3-losses puts SB3's two forms on our side, to see
whether anything else differs. --double runs both sides in float64: float32 rounding alone grows (SAC's policy
amplifies it, to 1e-3 within ~100 steps on Hopper), float64's stays near 1e-15, so a gap that is still there
in float64 is a difference of the math.

Runs in the SB3 environment (benchmarks/reports/requirements-sb3.txt). Our side is the script's own functions; the
loop's few lines between them (the loss of Eq. (5) with one component, the actor's and temperature's steps) are
repeated here and must be kept as the scripts have them.
"""

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet_envs_gymnasium  # noqa: F401  (registers the *BulletEnv-v0 ids)
import torch
import torch.distributions.normal
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reports"))  # benchmarks/reports/: peer_sb3.py's settings
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from peer_sb3 import evaluate, settings  # noqa: E402
import maper_sac  # noqa: E402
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


class Draws:
    """Hands out pre-drawn standard normals in a given order, in place of torch's own draws."""

    def __init__(self, draws):
        self.queue = iter(draws)

    def __call__(self, *args, **kwargs):
        return next(self.queue).clone()


def largest_gap(ours, theirs) -> float:
    return max((a - b).abs().max().item() for a, b in zip(ours, theirs))


def feed(sb3, data, indices):
    """SB3's buffer hands out our batches, in order: `indices` are the rows of `data` of each gradient step."""
    obs, actions, rewards, next_obs, terms = data
    queue = iter(indices)

    def sample(*_, **__):
        i = next(queue)
        return ReplayBufferSamples(obs[i], actions[i], next_obs[i], terms[i, None], rewards[i, None])

    sb3.replay_buffer.sample = sample


def batch_of(data, i) -> Batch:
    obs, actions, rewards, next_obs, terms = data
    return Batch(obs[i], actions[i], rewards[i], next_obs[i], terms[i], torch.ones(len(i)), i)


def td3_check(args, env, kwargs, data, indices, bursts_done):
    """TD3: SB3's mu.{0,2,4} and qf{0,1}.{0,2,4} are our net.{0,2,4}; the target-policy noise is the same
    because both sides draw one normal per step from torch's generator, seeded alike per burst."""
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    hidden = kwargs["policy_kwargs"]["net_arch"]
    sb3 = TD3("MlpPolicy", env, seed=args.seed, device="cpu", **kwargs)
    sb3.set_logger(configure(None, []))  # train() logs; learn() would have set this up
    actor, actor_target = (maper_td3.Actor(obs_dim, env.action_space, hidden) for _ in range(2))
    qf1, qf2, qf1_target, qf2_target = (maper_td3.MaCN(obs_dim, action_dim, hidden, False, False) for _ in range(4))
    groups = {"actor": [(actor, sb3.actor.mu)], "critics": [(qf1, sb3.critic.qf0), (qf2, sb3.critic.qf1)],
              "targets": [(actor_target, sb3.actor_target.mu), (qf1_target, sb3.critic_target.qf0),
                          (qf2_target, sb3.critic_target.qf1)]}
    for ours, theirs in sum(groups.values(), []):
        ours.net.load_state_dict(theirs.state_dict())
    for module in (sb3.policy, actor, actor_target, qf1, qf2, qf1_target, qf2_target):
        module.to(args.dtype)
    q_optimizer = torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], lr=kwargs["learning_rate"], fused=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=kwargs["learning_rate"], fused=True)
    online_params = [*actor.parameters(), *qf1.parameters(), *qf2.parameters()]
    target_params = [*actor_target.parameters(), *qf1_target.parameters(), *qf2_target.parameters()]
    feed(sb3, data, indices)
    updates, steps = 0, kwargs["gradient_steps"]
    for burst in range(args.bursts):
        noise_seed = 1_000 + burst
        torch.manual_seed(noise_seed)  # the target-policy noise: one normal draw per step on both sides
        sb3.train(gradient_steps=steps, batch_size=kwargs["batch_size"])
        torch.manual_seed(noise_seed)
        for i in indices[burst * steps:(burst + 1) * steps]:
            batch = batch_of(data, i)
            _, squared, _ = maper_td3.critic_errors(qf1, qf2, qf1_target, qf2_target, actor_target, batch,
                                                    kwargs["gamma"], "real", kwargs["target_policy_noise"],
                                                    kwargs["target_noise_clip"])
            qf_loss = (batch.weights * squared).mean(2).sum(1).sum()  # Eq. (5) with the Q component alone, xi = 1
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            updates += 1
            if updates % kwargs["policy_delay"] == 0:
                actor_loss = -(batch.weights * qf1.q(batch.obs, actor(batch.obs))).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                maper_td3.soft_update(target_params, online_params, kwargs["tau"])
        bursts_done(burst, {name: [largest_gap(ours.net.parameters(), theirs.parameters()) for ours, theirs in pairs]
                            for name, pairs in groups.items()})
    actor.net.load_state_dict(sb3.actor.mu.state_dict())
    return sb3, actor, qf1, qf2, maper_td3.evaluate


class SquashedLogStd(torch.nn.Module):
    """maper_sac.py's log-std: tanh of the output rescaled into [LOG_STD_MIN, LOG_STD_MAX] (SB3's clip to [-20, 2]
    after it then leaves it as it is)."""

    def forward(self, x):
        return maper_sac.LOG_STD_MIN + 0.5 * (maper_sac.LOG_STD_MAX - maper_sac.LOG_STD_MIN) * (torch.tanh(x) + 1)


def sac_actor_state(sb3) -> dict:
    """SB3's actor as our Actor's weights: latent_pi.{0,2} are our net.{0,2}; mu and log_std, stacked, our net.4."""
    a = sb3.actor
    return {"net.0.weight": a.latent_pi[0].weight, "net.0.bias": a.latent_pi[0].bias,
            "net.2.weight": a.latent_pi[2].weight, "net.2.bias": a.latent_pi[2].bias,
            "net.4.weight": torch.cat([a.mu.weight, a.log_std[0].weight]),
            "net.4.bias": torch.cat([a.mu.bias, a.log_std[0].bias])}


def sac_check(args, env, kwargs, data, indices, bursts_done):
    """SAC, in SAC.train's order: the action at s and its log-probability, the temperature's step (SB3 steps it
    first, we last: each step's losses use the temperature from before it on both sides), the critic's target
    with the action at s', the critics' step, the actor's loss on the stepped critics, the actor's step, the
    targets."""
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    hidden = kwargs["policy_kwargs"]["net_arch"]
    sb3 = SAC("MlpPolicy", env, seed=args.seed, device="cpu", **kwargs)
    sb3.set_logger(configure(None, []))
    sb3.actor.log_std = torch.nn.Sequential(sb3.actor.log_std, SquashedLogStd())  # the same parameters, our squash
    actor = maper_sac.Actor(obs_dim, env.action_space, hidden)
    actor.net.load_state_dict({k[4:]: v.detach().clone() for k, v in sac_actor_state(sb3).items()})
    qf1, qf2, qf1_target, qf2_target = (maper_sac.MaCN(obs_dim, action_dim, hidden, False, False) for _ in range(4))
    critics = [(qf1, sb3.critic.qf0), (qf2, sb3.critic.qf1), (qf1_target, sb3.critic_target.qf0),
               (qf2_target, sb3.critic_target.qf1)]
    for ours, theirs in critics:
        ours.net.load_state_dict(theirs.state_dict())
    for module in (sb3.policy, actor, qf1, qf2, qf1_target, qf2_target):
        module.to(args.dtype)
    sb3.log_ent_coef.data = sb3.log_ent_coef.data.to(args.dtype)
    lr, target_entropy = kwargs["learning_rate"], -float(action_dim)
    assert sb3.target_entropy == target_entropy
    log_alpha = torch.tensor(np.log(1.0), dtype=args.dtype, requires_grad=True)  # ent_coef "auto_1.0"
    q_optimizer = torch.optim.Adam([*qf1.parameters(), *qf2.parameters()], lr=lr, fused=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=lr, fused=True)
    alpha_optimizer = torch.optim.Adam([log_alpha], lr=lr, fused=True)
    online_params = [*qf1.parameters(), *qf2.parameters()]
    target_params = [*qf1_target.parameters(), *qf2_target.parameters()]
    alpha = log_alpha.exp().detach()
    feed(sb3, data, indices)
    steps, batch_size = kwargs["gradient_steps"], kwargs["batch_size"]
    generator = torch.Generator().manual_seed(args.seed + 1)
    for burst in range(args.bursts):
        # per step, the normals of the action at s and of the action at s': SB3 draws them in that order, we the other
        at_s, at_next = ([torch.randn(batch_size, action_dim, generator=generator, dtype=args.dtype)
                                 for _ in range(steps)] for _ in range(2))
        standard_normal = torch.distributions.normal._standard_normal
        torch.distributions.normal._standard_normal = Draws([x for pair in zip(at_s, at_next) for x in pair])
        try:
            sb3.train(gradient_steps=steps, batch_size=batch_size)
        finally:
            torch.distributions.normal._standard_normal = standard_normal
        randn_like = torch.randn_like
        torch.randn_like = Draws([x for pair in zip(at_next, at_s) for x in pair])
        try:
            for i in indices[burst * steps:(burst + 1) * steps]:
                batch = batch_of(data, i)
                _, squared, _ = maper_sac.critic_errors(qf1, qf2, qf1_target, qf2_target, actor, alpha, batch,
                                                        kwargs["gamma"], "real")
                qf_loss = (batch.weights * squared).mean(2).sum(1).sum()  # Eq. (5), the Q component alone
                if args.sb3_losses:  # SB3 halves the sum of the twins' squared errors
                    qf_loss = 0.5 * qf_loss
                q_optimizer.zero_grad()
                qf_loss.backward()
                q_optimizer.step()
                qf1.requires_grad_(False)
                qf2.requires_grad_(False)
                pi, log_pi = actor.get_action(batch.obs)
                q1_pi, q2_pi = qf1.q(batch.obs, pi), qf2.q(batch.obs, pi)
                actor_loss = (batch.weights * (alpha * log_pi - torch.min(q1_pi, q2_pi))).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                qf1.requires_grad_(True)
                qf2.requires_grad_(True)
                temperature = log_alpha if args.sb3_losses else log_alpha.exp()
                alpha_loss = (batch.weights * (-temperature * (log_pi.detach() + target_entropy))).mean()
                alpha_optimizer.zero_grad()
                alpha_loss.backward()
                alpha_optimizer.step()
                alpha = log_alpha.exp().detach()
                maper_sac.soft_update(target_params, online_params, kwargs["tau"])
        finally:
            torch.randn_like = randn_like
        theirs = sac_actor_state(sb3)
        critic_gaps = [largest_gap(ours.net.parameters(), theirs.parameters()) for ours, theirs in critics]
        bursts_done(burst, {"actor": [largest_gap([actor.state_dict()[k] for k in theirs], theirs.values())],
                            "critics": critic_gaps[:2], "targets": critic_gaps[2:],
                            "log alpha": [(log_alpha - sb3.log_ent_coef).abs().max().item()]})
    actor.net.load_state_dict({k[4:]: v.detach().clone() for k, v in sac_actor_state(sb3).items()})
    return sb3, actor, qf1, qf2, maper_sac.evaluate


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=["td3", "sac"], default="td3")
    parser.add_argument("--env-id", default="HopperBulletEnv-v0")
    parser.add_argument("--bursts", type=int, default=4, help="bursts of 64 gradient steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=3, help="then both evaluations of SB3's final actor")
    parser.add_argument("--double", action="store_true",
                        help="both sides in float64: rounding gaps shrink to ~1e-15, a real difference does not")
    parser.add_argument("--sb3-losses", action="store_true",
                        help="SAC: our side takes SB3's two loss forms, the critics' loss halved and the temperature's "
                             "-log(alpha) * (log pi + target)")
    args = parser.parse_args()
    args.dtype = torch.float64 if args.double else torch.float32
    if args.double:  # SB3 casts a Box observation to float32 (`obs.float()`) before its networks: keep float64
        import stable_baselines3.common.policies

        stable_baselines3.common.policies.preprocess_obs = lambda obs, *_, **__: obs
    torch.set_num_threads(1)
    kwargs = settings(args.algo)
    env = gym.make(args.env_id)
    if not (np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)):
        parser.error(f"{args.env_id}'s actions are not in [-1, 1]: SB3 stores them rescaled, we do not, so the "
                     "critics' inputs would differ (every *BulletEnv-v0 is in [-1, 1])")
    # the same batches for both: drawn here once, handed to SB3 through its buffer's `sample`
    data = [x.to(args.dtype) for x in transitions(args.env_id, 5_000, args.seed)]
    generator = torch.Generator().manual_seed(args.seed)
    indices = [torch.randint(len(data[0]), (kwargs["batch_size"],), generator=generator)
               for _ in range(args.bursts * kwargs["gradient_steps"])]
    print(f"{args.algo.upper()} on {args.env_id}: max |ours - SB3| over each network's weights, after each burst of "
          f"{kwargs['gradient_steps']} steps")

    def bursts_done(burst: int, gaps: dict):
        print(f"burst {burst + 1}: " + ", ".join(name + " " + " ".join(f"{gap:.1e}" for gap in group)
                                                 for name, group in gaps.items()))

    check = td3_check if args.algo == "td3" else sac_check
    sb3, actor, qf1, qf2, our_evaluate = check(args, env, kwargs, data, indices, bursts_done)
    for module in (sb3.policy, actor, qf1, qf2):  # both evaluations take float32 observations
        module.float()

    # the evaluation: SB3's actor evaluated by peer_sb3.py (SB3's predict) and, its weights in ours, by our script
    eval_env = gym.make(args.env_id)
    ours = our_evaluate(actor, qf1, qf2, eval_env, args.eval_episodes, 10_000, "cpu", kwargs["gamma"])["returns"]
    theirs = evaluate(sb3, eval_env, args.eval_episodes, 10_000)
    print(f"evaluation of SB3's actor, {args.eval_episodes} episodes from reset(seed=10,000 + i): by maper_{args.algo}.py "
          f"{np.mean(ours):.4f}, by peer_sb3.py (SB3's predict) {theirs:.4f}")


if __name__ == "__main__":
    main()
