"""Where an MBPO epoch's time goes on the CPU, op by op: is it the maths (matrix products) or the overhead around it?

An epoch of maper_mbpo.py on Hopper is 20,000 SAC updates plus four model trainings (docs/results.md). This times
both at Hopper-v5's sizes (11-dim states, 3-dim actions; SAC 2 x 256, the ensemble 7 x 4 x 200), one thread, and
splits their time with torch.profiler into the matrix products (mm, addmm, bmm, baddbmm: the FLOPs the algorithm
asks for) and everything else (activations, Adam, sampling, copies, Python). It then times the same products alone
at the same shapes, so "achieved" can be read against what this core does on those shapes at best:

  python benchmarks/diagnostics/mbpo_profile.py                 # plain MBPO's SAC update and MaPER's
  python benchmarks/diagnostics/mbpo_profile.py --updates 300 --model-epochs 3
  python benchmarks/diagnostics/mbpo_profile.py --top 12 --batched-twins

--top N lists the N largest ops of a plain update. --batched-twins times a change that was tried and not kept: the
two critics (and the two targets) as one network whose layers hold both twins' weights, (2, in, out), one baddbmm per
layer (as the dynamics ensemble runs), against the update above, rounds interleaved, and says whether their losses
are the same bit for bit.

The SAC update is the loop's (maper_mbpo.py: mixed_batch, critic_errors, the Eq. (5) loss, the actor and
temperature steps, the soft update, the priority update), on pools of random transitions (20k real, 100k model).
"""

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
import maper_mbpo as mbpo  # noqa: E402
from common import DynamicLossWeights, ReplayBuffer  # noqa: E402

OBS_DIM, ACTION_DIM, HIDDEN, MODEL_HIDDEN, MEMBERS = 11, 3, (256, 256), (200, 200, 200, 200), 7
MATMULS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm"}


def sac_agent(replay: str) -> dict:
    torch.manual_seed(0)
    heads = dict(reward_head=replay == "maper", transition_head=replay == "maper")
    critics = [mbpo.MaCN(OBS_DIM, ACTION_DIM, HIDDEN, **heads) for _ in range(4)]
    for online, target in zip(critics[:2], critics[2:]):
        target.load_state_dict(online.state_dict())
    actor = mbpo.Actor(OBS_DIM, gym.spaces.Box(-1, 1, (ACTION_DIM,)), HIDDEN)
    log_alpha = torch.zeros((), requires_grad=True)
    online = [*critics[0].parameters(), *critics[1].parameters()]
    prioritized = dict(prioritized=replay != "uniform", alpha=0.5, eps=1e-6)
    pools = [ReplayBuffer(capacity, (OBS_DIM,), (ACTION_DIM,), torch.device("cpu"), seed=seed, **prioritized)
             for capacity, seed in ((1_000_000, 0), (400_000, 1))]
    rng = np.random.default_rng(0)
    for pool, n in zip(pools, (20_000, 100_000)):
        pool.add(rng.standard_normal((n, OBS_DIM)), rng.standard_normal((n, OBS_DIM)), rng.uniform(-1, 1, (n, ACTION_DIM)),
                 rng.standard_normal(n), np.zeros(n))
    k = 3 if replay == "maper" else 1
    adam = dict(lr=3e-4, fused=True)
    return dict(replay=replay, critics=critics, actor=actor, log_alpha=log_alpha, online=online,
                errors=lambda batch, alpha: mbpo.critic_errors(*critics, actor, alpha, batch, 0.99, "model")[:2],
                min_q=lambda obs, pi: torch.min(critics[0](obs, pi)[0], critics[1](obs, pi)[0]),
                target=[*critics[2].parameters(), *critics[3].parameters()], pools=pools,
                q_opt=torch.optim.Adam(online, **adam), actor_opt=torch.optim.Adam(actor.parameters(), **adam),
                alpha_opt=torch.optim.Adam([log_alpha], **adam), xi=torch.ones(k), weights=DynamicLossWeights(k))


def sac_update(a: dict, n_real: int = 12, n_model: int = 244) -> list:
    """One SAC update as maper_mbpo.py's loop makes it (Table B.2: batch 256, 5% real); its critic and actor losses."""
    rb, pool = a["pools"]
    alpha = a["log_alpha"].exp().detach()
    batch = mbpo.mixed_batch(rb, pool, n_real, n_model, 1.0)
    w = batch.weights
    delta_q, squared = a["errors"](batch, alpha)  # Eq. (4)'s errors of both twins
    component_losses = (w * squared).mean(2).sum(1)
    qf_loss = (a["xi"] * component_losses).sum()  # Eq. (5)
    a["q_opt"].zero_grad()
    qf_loss.backward()
    a["q_opt"].step()
    for p in a["online"]:
        p.requires_grad_(False)
    pi, log_pi = a["actor"].get_action(batch.obs)
    actor_loss = (w * (alpha * log_pi - a["min_q"](batch.obs, pi))).mean()
    a["actor_opt"].zero_grad()
    actor_loss.backward()
    a["actor_opt"].step()
    for p in a["online"]:
        p.requires_grad_(True)
    alpha_loss = (w * (-a["log_alpha"].exp() * (log_pi.detach() - 1.0))).mean()
    a["alpha_opt"].zero_grad()
    alpha_loss.backward()
    a["alpha_opt"].step()
    with torch.no_grad():
        mbpo.soft_update(a["target"], a["online"], 0.005)
        if a["replay"] != "uniform":
            sigma = mbpo.priorities(delta_q, squared, a["xi"], a["replay"]).cpu().numpy()
            rb.update_priorities(batch.indices[:n_real], sigma[:n_real])
            pool.update_priorities(batch.indices[n_real:], sigma[n_real:])
        a["weights"].add(component_losses)
    if a["weights"].steps == 64:
        a["xi"] = torch.as_tensor(a["weights"].end_window(), dtype=torch.float32)
    return [qf_loss.detach(), actor_loss.detach()]


def measure(work, n: int) -> tuple:
    """Wall-clock seconds per call of `work` (timed without the profiler, whose bookkeeping slows small ops), then the
    profiled shares: (seconds, share of self CPU time in matrix products, their GFLOP/s there)."""
    start = time.perf_counter()
    for _ in range(n):
        work()
    wall = (time.perf_counter() - start) / n
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        for _ in range(n):
            work()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    products = [e for e in events if e.key in MATMULS]
    seconds = sum(e.self_cpu_time_total for e in products) / 1e6
    return wall, seconds * 1e6 / total, sum(e.flops for e in products) / seconds / 1e9, events


class BatchedTwins(torch.nn.Module):
    """Two of maper_mbpo.py's MaCNs (separate networks) as one: layer i's weights stacked as (2, in, out)."""

    def __init__(self, first, second):
        super().__init__()
        layers = [[m for m in critic.net if isinstance(m, torch.nn.Linear)] for critic in (first, second)]
        self.reward_head, self.transition_head = first.reward_head, first.transition_head
        self.weights = torch.nn.ParameterList(
            torch.nn.Parameter(torch.stack([t[i].weight.detach().T for t in layers]).contiguous())
            for i in range(len(layers[0])))
        self.biases = torch.nn.ParameterList(
            torch.nn.Parameter(torch.stack([t[i].bias.detach()[None] for t in layers])) for i in range(len(layers[0])))

    def forward(self, obs, actions):
        """Q (2, B), R_hat (2, B) or None, s'_hat (2, B, |S|) or None: one row per twin."""
        x = torch.cat([obs, actions], 1)
        x = x.expand(2, *x.shape)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < len(self.weights) - 1:
                x = torch.relu(x)
        r_hat = x[..., 1] if self.reward_head else None
        return x[..., 0], r_hat, x[..., 1 + int(self.reward_head):] if self.transition_head else None


def batched_agent(replay: str) -> dict:
    """sac_agent(replay) with its critics made one BatchedTwins and its targets another (the same weights): the same
    update, Eq. (4)'s errors written for (2, B) outputs."""
    a = sac_agent(replay)
    qf, qf_target = BatchedTwins(*a["critics"][:2]), BatchedTwins(*a["critics"][2:])

    def errors(batch, alpha):
        q, r_hat, s_hat = qf(batch.obs, batch.actions)
        with torch.no_grad():
            next_actions, next_log_pi = a["actor"].get_action(batch.next_obs)
            q_next = qf_target(batch.next_obs, next_actions)[0]
            reward = 0.5 * (r_hat[0] + r_hat[1]) if r_hat is not None else batch.rewards
            v_next = torch.min(q_next[0], q_next[1]) - alpha * next_log_pi
            target = reward + 0.99 * (1.0 - batch.terminations) * v_next
        delta_q = q - target
        squared = [delta_q.square()]
        if r_hat is not None:
            squared += [(r_hat - batch.rewards).square(), (s_hat - batch.next_obs).square().mean(2)]
        return delta_q, torch.stack(squared)

    def min_q(obs, pi):
        q = qf(obs, pi)[0]
        return torch.min(q[0], q[1])

    a.update(critics=[qf, qf_target], online=list(qf.parameters()), target=list(qf_target.parameters()),
             q_opt=torch.optim.Adam(qf.parameters(), lr=3e-4, fused=True), errors=errors, min_q=min_q)
    return a


def compare_batched_twins(replay: str, rounds: int = 12, steps: int = 40) -> str:
    """A table row: ms per update of the separate critics and of the batched twins (median of interleaved rounds,
    after two rounds of warm-up), their ratio, and whether five updates from the same weights and random draws
    give the same losses bit for bit."""
    separate, batched = sac_agent(replay), batched_agent(replay)
    same = True
    for i in range(5):
        torch.manual_seed(i)
        expected = sac_update(separate)
        torch.manual_seed(i)
        same &= all(torch.equal(x, y) for x, y in zip(expected, sac_update(batched)))
    times = {"separate": [], "batched": []}
    for round_ in range(rounds + 2):
        for name, agent in (("separate", separate), ("batched", batched)):
            start = time.perf_counter()
            for _ in range(steps):
                sac_update(agent)
            if round_ >= 2:
                times[name].append((time.perf_counter() - start) / steps)
    a, b = np.median(times["separate"]), np.median(times["batched"])
    name = "plain MBPO" if replay == "uniform" else "MBPO + MaPER"
    return f"| {name} | {a * 1e3:.2f} | {b * 1e3:.2f} | {b / a:.3f} | {'yes' if same else 'no'} |"


def product_peak(shapes, rounds: int = 200) -> float:
    """GFLOP/s of this core on the given (batch, m, k, n) products, timed alone."""
    flops, seconds = 0.0, 0.0
    for b, m, k, n in shapes:
        x, y = torch.randn(b, m, k), torch.randn(b, k, n)
        for _ in range(10):
            torch.bmm(x, y)
        start = time.perf_counter()
        for _ in range(rounds):
            torch.bmm(x, y)
        seconds += time.perf_counter() - start
        flops += 2.0 * b * m * k * n * rounds
    return flops / seconds / 1e9


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=300, help="SAC updates timed, then profiled, per mode")
    parser.add_argument("--model-data", type=int, default=20_000, help="real transitions the ensemble trains on")
    parser.add_argument("--model-epochs", type=int, default=3, help="ensemble training epochs timed, then profiled")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--top", type=int, default=0, help="list this many of a plain update's largest ops")
    parser.add_argument("--batched-twins", action="store_true",
                        help="time the twin critics as one batched network beside the update")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"`python benchmarks/diagnostics/mbpo_profile.py {' '.join(sys.argv[1:])}` (torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s))\n")
    print("| part | ms each | matrix products' share of the time | their GFLOP/s there |")
    print("|---|---|---|---|")
    for replay in ("uniform", "maper"):
        agent = sac_agent(replay)
        for _ in range(30):  # warm up
            sac_update(agent)
        wall, share, gflops, events = measure(lambda: sac_update(agent), args.updates)
        name = "plain MBPO" if replay == "uniform" else "MBPO + MaPER"
        print(f"| SAC update, {name} | {wall * 1e3:.2f} | {share:.0%} | {gflops:.0f} |")
        if replay == "uniform":
            plain_events = events
    torch.manual_seed(0)
    model_args = mbpo.Args(model_max_epochs=1, model_patience=10 ** 6)
    model = mbpo.Ensemble(OBS_DIM, ACTION_DIM, MODEL_HIDDEN, MEMBERS)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    inputs, targets = torch.randn(args.model_data, OBS_DIM + ACTION_DIM), torch.randn(args.model_data, 1 + OBS_DIM)
    rng = np.random.default_rng(0)
    mbpo.train_model(model, optimizer, inputs[:2000], targets[:2000], model_args, rng)  # warm up
    wall, share, gflops, _ = measure(lambda: mbpo.train_model(model, optimizer, inputs, targets, model_args, rng),
                                  args.model_epochs)
    print(f"| ensemble training epoch ({args.model_data:,} transitions, {MEMBERS} members, its held-out check "
          f"included) | {wall * 1e3:.0f} | {share:.0%} | {gflops:.0f} |")
    if args.top:
        total = sum(e.self_cpu_time_total for e in plain_events)
        print(f"\nThe largest ops of a plain SAC update ({sum(e.count for e in plain_events) / args.updates:.0f} ops per "
              "update in all):\n\n| op | share of the time | calls per update |\n|---|---|---|")
        for e in sorted(plain_events, key=lambda e: -e.self_cpu_time_total)[:args.top]:
            print(f"| `{e.key}` | {e.self_cpu_time_total / total:.1%} | {e.count / args.updates:.0f} |")
    if args.batched_twins:
        print("\nThe twin critics as one batched network, against two (ms per update, interleaved rounds):\n\n"
              "| update | separate critics | batched twins | batched / separate | the same losses, bit for bit |\n"
              "|---|---|---|---|---|")
        for replay in ("uniform", "maper"):
            print(compare_batched_twins(replay))
    sac_shapes = [(1, 256, 256, 256), (1, 256, 14, 256), (1, 256, 256, 1)]
    model_shapes = [(MEMBERS, 256, 200, 200), (MEMBERS, 256, 14, 200), (MEMBERS, 256, 200, 24)]
    print(f"\nThe same products alone: SAC's layer shapes (batch 256) {product_peak(sac_shapes):.0f} GFLOP/s, the "
          f"ensemble's ({MEMBERS} x minibatch 256) {product_peak(model_shapes):.0f} GFLOP/s on this core.")


if __name__ == "__main__":
    main()
