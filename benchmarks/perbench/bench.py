#!/usr/bin/env python
"""Side-by-side micro-benchmark of proportional PER buffers (CPU).

Usage (from the project's root; the venv comes from setup.sh, which prints its path):
    $VENV/bin/python benchmarks/perbench/bench.py all project,ref,tianshou,cpprb humanoid
    $VENV/bin/python benchmarks/perbench/bench.py all                 # every impl x scenario
    venv/bin/python bench.py check               # sampling-distribution / IS-weight check, all impls
    venv/bin/python bench.py one IMPL SCENARIO   # a single run, prints one JSON line
IMPL in: ref, ref_bmax, ref_hybrid, ref_torch, ref_uniform, cpprb, tianshou, torchrl, sb3
SCENARIO in: humanoid (cap 1e6, obs 44 f32, act 17, B=256), atari (cap 1e5, obs 4x84x84 u8, act 1, B=32)

Timings are medians over repetitions (REPS); min/max of the repetitions are kept too.
Env: REPS (default 7), STEP_REPS (default 5), TAG (results_<TAG>.json), MALLOC=fixed|default
(fixed, the default, pins glibc's mmap/trim thresholds in the child processes; see sub()).
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ALPHA, BETA = 0.7, 0.4
IMPLS = ["project", "ref", "ref_bmax", "ref_hybrid", "ref_torch", "ref_uniform", "cpprb", "tianshou", "torchrl", "sb3"]
SCEN = {
    "humanoid": dict(cap=1_000_000, obs_shape=(44,), obs_dtype=np.float32, act_dim=17, B=256,
                     n_add=1000, n_ops=300, n_steps=2000),
    "atari": dict(cap=100_000, obs_shape=(4, 84, 84), obs_dtype=np.uint8, act_dim=1, B=32,
                  n_add=1000, n_ops=300, n_steps=2000),
}
REPS = int(os.environ.get("REPS", 7))
STEP_REPS = int(os.environ.get("STEP_REPS", 5))


# --------------------------------------------------------------------------- adapters
class Ref:
    """Own numpy reference (refper.py): sum+min tree, stratified sampling, global-min IS norm."""
    name = "ref"
    track_min = True
    prioritized = True

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        sys.path.insert(0, HERE)
        from refper import NumpyPER
        self.rb = NumpyPER(cap, obs_shape, act_dim, obs_dtype, ALPHA, BETA, track_min=self.track_min)
        self.B = B

    def prefill_chunk(self, o, a, r, no, d, p):
        self.rb.add_batch(o, a, r, no, d, priorities=p)

    def add_one(self, o, a, r, no, d):
        self.rb.add(o, a, r, no, d)

    def sample(self):
        batch, idx = self.rb.sample(self.B)
        return batch, idx, batch["weights"]

    def native_idx(self, idx):
        return idx

    def native_prio(self, p):
        return p

    def update(self, idx, p):
        self.rb.update_priorities(idx, p)

    @staticmethod
    def version():
        return "own (refper.py)"


class RefBmax(Ref):
    """Same, but sum tree only; IS weights normalised by the batch max (no min tree)."""
    name = "ref_bmax"
    track_min = False


class RefHybrid(Ref):
    """Same as ref, but top 10 tree levels handled densely (cumsum+searchsorted / strided rebuild)."""
    name = "ref_hybrid"

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        sys.path.insert(0, HERE)
        from refper import HybridNumpyPER
        self.rb = HybridNumpyPER(cap, obs_shape, act_dim, obs_dtype, ALPHA, BETA, top=10)
        self.B = B


class RefUniform(Ref):
    """ref storage, uniform indices + the same gather (no tree): numpy gather floor."""
    name = "ref_uniform"
    prioritized = False

    def sample(self):
        rb = self.rb
        idx = rb.rng.integers(0, rb.n, self.B)
        return (dict(obs=rb.obs[idx], act=rb.act[idx], rew=rb.rew[idx], next_obs=rb.next_obs[idx],
                     done=rb.done[idx]), None, None)


class RefTorch(Ref):
    """Straight torch (CPU tensors) port of ref: prices torch per-op overhead."""
    name = "ref_torch"

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        sys.path.insert(0, HERE)
        import torch
        from refper import TorchPER
        self.torch = torch
        self.rb = TorchPER(cap, obs_shape, act_dim, obs_dtype, ALPHA, BETA)
        self.B = B

    def native_idx(self, idx):
        return self.torch.from_numpy(idx.astype(np.int64))

    def native_prio(self, p):
        return self.torch.from_numpy(p.astype(np.float32))

    @staticmethod
    def version():
        return "own (refper.py, torch CPU)"


class Cpprb:
    name = "cpprb"
    prioritized = True

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        from cpprb import PrioritizedReplayBuffer
        env_dict = {"obs": {"shape": obs_shape, "dtype": obs_dtype},
                    "act": {"shape": act_dim, "dtype": np.float32},
                    "rew": {"dtype": np.float32},
                    "next_obs": {"shape": obs_shape, "dtype": obs_dtype},
                    "done": {"dtype": np.float32}}
        self.rb = PrioritizedReplayBuffer(cap, env_dict, alpha=ALPHA)
        self.B = B

    def prefill_chunk(self, o, a, r, no, d, p):
        self.rb.add(obs=o, act=a, rew=r, next_obs=no, done=d, priorities=p)

    def add_one(self, o, a, r, no, d):
        self.rb.add(obs=o, act=a, rew=r, next_obs=no, done=d)

    def sample(self):
        s = self.rb.sample(self.B, beta=BETA)
        return s, s["indexes"], s["weights"]

    def native_idx(self, idx):
        return idx.astype(np.uint64)

    def native_prio(self, p):
        return p.astype(np.float32)

    def update(self, idx, p):
        self.rb.update_priorities(idx, p)

    @staticmethod
    def version():
        from importlib.metadata import version
        return version("cpprb")


class Tianshou:
    name = "tianshou"
    prioritized = True

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        from tianshou.data import Batch, PrioritizedReplayBuffer
        self.Batch = Batch
        self.rb = PrioritizedReplayBuffer(cap, alpha=ALPHA, beta=BETA)  # weight_norm=True (default)
        self.B = B
        self.cap = cap
        self._pos = 0

    def _mk(self, o, a, r, no, d):
        return self.Batch(obs=o, act=a, rew=r, terminated=d, truncated=False, obs_next=no, info={})

    def prefill_chunk(self, o, a, r, no, d, p):
        # tianshou's ReplayBuffer.add takes one transition; fill its arrays directly (private API),
        # which leaves the same state as 1e6 adds, then set priorities via the public update_weight.
        rb = self.rb
        if len(rb._meta.get_keys()) == 0:
            rb.add(self._mk(o[0], a[0], float(r[0]), no[0], bool(d[0])))
        k = len(o)
        sl = slice(self._pos, self._pos + k)
        m = rb._meta
        m.obs[sl] = o
        m.act[sl] = a
        m.rew[sl] = r
        m.obs_next[sl] = no
        m.terminated[sl] = d.astype(bool)
        m.truncated[sl] = False
        m.done[sl] = d.astype(bool)
        self._pos += k
        rb._size = min(self._pos, self.cap)
        rb._insertion_idx = self._pos % self.cap
        rb._ep_start_idx = 0
        rb.update_weight(np.arange(sl.start, sl.stop), p)

    def add_one(self, o, a, r, no, d):
        self.rb.add(self._mk(o, a, r, no, d))

    def sample(self):
        batch, idx = self.rb.sample(self.B)
        return batch, idx, batch.weight

    def native_idx(self, idx):
        return idx

    def native_prio(self, p):
        return p

    def update(self, idx, p):
        self.rb.update_weight(idx, p)

    @staticmethod
    def version():
        import tianshou
        return tianshou.__version__


class TianshouNoNorm(Tianshou):
    """check only: tianshou with weight_norm=False, to expose the raw weight definition."""
    name = "tianshou_nonorm"

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        super().__init__(cap, obs_shape, obs_dtype, act_dim, B)
        from tianshou.data import PrioritizedReplayBuffer
        self.rb = PrioritizedReplayBuffer(cap, alpha=ALPHA, beta=BETA, weight_norm=False)


class TorchRL:
    name = "torchrl"
    prioritized = True

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        import torch
        from tensordict import TensorDict
        from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
        self.torch, self.TD = torch, TensorDict
        self.rb = TensorDictPrioritizedReplayBuffer(
            alpha=ALPHA, beta=BETA, storage=LazyTensorStorage(cap), batch_size=B,
            priority_key="td_error")
        self.B = B
        self._pos = 0

    def _td(self, o, a, r, no, d, bs):
        t = self.torch
        return self.TD({"obs": t.as_tensor(o), "action": t.as_tensor(a),
                        "reward": t.as_tensor(r, dtype=t.float32).reshape(*bs, 1),
                        "done": t.as_tensor(d, dtype=t.bool).reshape(*bs, 1),
                        "next": {"obs": t.as_tensor(no)}}, batch_size=bs)

    def prefill_chunk(self, o, a, r, no, d, p):
        k = len(o)
        self.rb.extend(self._td(o, a, r, no, d, [k]))
        idx = self.torch.arange(self._pos, self._pos + k)
        self.rb.update_priority(idx, self.torch.from_numpy(p.astype(np.float32)))
        self._pos += k

    def add_one(self, o, a, r, no, d):
        self.rb.add(self._td(o, a, r, no, d, []))

    def sample(self):
        td = self.rb.sample()
        return td, td["index"], td["priority_weight"]

    def native_idx(self, idx):
        return self.torch.from_numpy(idx.astype(np.int64))

    def native_prio(self, p):
        return self.torch.from_numpy(p.astype(np.float32))

    def update(self, idx, p):
        self.rb.update_priority(idx, p)

    @staticmethod
    def version():
        import tensordict
        import torch
        import torchrl
        return f"{torchrl.__version__} (tensordict {tensordict.__version__}, torch {torch.__version__}, ext rebuilt)"


class SB3:
    """stable-baselines3 uniform ReplayBuffer (no priorities): the floor."""
    name = "sb3"
    prioritized = False

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        from gymnasium import spaces
        from stable_baselines3.common.buffers import ReplayBuffer
        if obs_dtype == np.uint8:
            osp = spaces.Box(0, 255, obs_shape, np.uint8)
        else:
            osp = spaces.Box(-np.inf, np.inf, obs_shape, np.float32)
        asp = spaces.Box(-1, 1, (act_dim,), np.float32)
        self.rb = ReplayBuffer(cap, osp, asp, device="cpu", n_envs=1,
                               optimize_memory_usage=False, handle_timeout_termination=False)
        self.B = B
        self._pos = 0
        self.cap = cap

    def prefill_chunk(self, o, a, r, no, d, p):
        # SB3 add() takes one env step; fill arrays directly (same resulting state).
        rb, k = self.rb, len(o)
        sl = slice(self._pos, self._pos + k)
        rb.observations[sl, 0] = o
        rb.next_observations[sl, 0] = no
        rb.actions[sl, 0] = a
        rb.rewards[sl, 0] = r
        rb.dones[sl, 0] = d
        self._pos += k
        rb.pos = self._pos % self.cap
        rb.full = self._pos >= self.cap

    def add_one(self, o, a, r, no, d):
        self.rb.add(o[None], no[None], a[None], np.array([r], np.float32), np.array([d]), [{}])

    def sample(self):
        s = self.rb.sample(self.B)
        return s, None, None

    @staticmethod
    def version():
        from importlib.metadata import version
        return version("stable-baselines3")


class Project:
    """The project's common/buffer.py ReplayBuffer (torch CPU storage, numpy sum+min tree)."""
    name = "project"
    prioritized = True

    def __init__(self, cap, obs_shape, obs_dtype, act_dim, B):
        import torch
        sys.path.insert(0, os.environ.get("PROJECT_DIR", os.getcwd()))
        from common import ReplayBuffer
        self.rb = ReplayBuffer(cap, obs_shape, (act_dim,), torch.device("cpu"), prioritized=True, alpha=ALPHA, eps=1e-6, seed=0)
        self.B = B

    def prefill_chunk(self, o, a, r, no, d, p):
        self.rb.add(o, no, a, r, d)
        idx = (self.rb.pos - len(o)) % self.rb.capacity + np.arange(len(o))
        self.rb.update_priorities(idx % self.rb.capacity, p)

    def add_one(self, o, a, r, no, d):
        self.rb.add(o[None], no[None], a[None], np.array([r], np.float32), np.array([d], np.float32))

    def sample(self):
        b = self.rb.sample(self.B, BETA)
        return b, b.indices, b.weights

    def native_idx(self, idx):
        return idx

    def native_prio(self, p):
        return p

    def update(self, idx, p):
        self.rb.update_priorities(idx, p)

    @staticmethod
    def version():
        return "project common/buffer.py"


ADAPTERS = {c.name: c for c in (Project, Ref, RefBmax, RefHybrid, RefUniform, RefTorch, Cpprb, Tianshou, TianshouNoNorm, TorchRL, SB3)}


# --------------------------------------------------------------------------- timing
def stats(vals):
    v = np.asarray(vals, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "reps": [round(float(x), 3) for x in v]}


def time_loop(fn, n):
    t0 = time.perf_counter_ns()
    fn(n)
    return (time.perf_counter_ns() - t0) / 1e3 / n  # us per op


def run_one(impl, scen):
    import torch
    cfg = SCEN[scen]
    cap, B = cfg["cap"], cfg["B"]
    rng = np.random.default_rng(0)
    A = ADAPTERS[impl]
    out = {"impl": impl, "scenario": scen, "version": A.version(), "B": B, "cap": cap,
           "torch_threads": torch.get_num_threads()}

    t0 = time.perf_counter()
    ad = A(cap, cfg["obs_shape"], cfg["obs_dtype"], cfg["act_dim"], B)
    # ---- prefill to full (random data, random priorities |N(0,1)|+0.01)
    chunk = 100_000 if scen == "humanoid" else 5_000
    if scen == "atari":
        frames = rng.integers(0, 256, size=(1000, *cfg["obs_shape"]), dtype=np.uint8)
    for s in range(0, cap, chunk):
        k = min(chunk, cap - s)
        if scen == "atari":
            sel = (np.arange(s, s + k) * 7) % 1000
            o, no = frames[sel], frames[(sel + 1) % 1000]
        else:
            o = rng.standard_normal((k, *cfg["obs_shape"]), dtype=np.float32)
            no = rng.standard_normal((k, *cfg["obs_shape"]), dtype=np.float32)
        a = rng.uniform(-1, 1, (k, cfg["act_dim"])).astype(np.float32)
        r = rng.standard_normal(k).astype(np.float32)
        d = (rng.random(k) < 0.001).astype(np.float32)
        p = (np.abs(rng.standard_normal(k)) + 0.01).astype(np.float64)
        ad.prefill_chunk(o, a, r, no, d, p)
    out["prefill_s"] = round(time.perf_counter() - t0, 2)

    # ---- (a) add: single transitions as an env loop hands them over (numpy arrays, float, bool)
    n_add = cfg["n_add"]
    if scen == "atari":
        trans = [(frames[i % 1000], rng.uniform(-1, 1, cfg["act_dim"]).astype(np.float32),
                  float(rng.standard_normal()), frames[(i + 1) % 1000], bool(rng.random() < 0.01))
                 for i in range(n_add)]
    else:
        trans = [(rng.standard_normal(cfg["obs_shape"], dtype=np.float32),
                  rng.uniform(-1, 1, cfg["act_dim"]).astype(np.float32),
                  float(rng.standard_normal()),
                  rng.standard_normal(cfg["obs_shape"], dtype=np.float32),
                  bool(rng.random() < 0.01)) for _ in range(n_add)]

    def add_loop(n):
        f = ad.add_one
        for i in range(n):
            f(*trans[i])

    add_loop(50)  # warm-up
    out["add_us"] = stats([time_loop(add_loop, n_add) for _ in range(REPS)])

    # ---- (b) sample B with IS weights + gathered arrays
    n_ops = cfg["n_ops"]

    def sample_loop(n):
        f = ad.sample
        for _ in range(n):
            f()

    sample_loop(20)
    out["sample_us"] = stats([time_loop(sample_loop, n_ops) for _ in range(REPS)])

    if A.prioritized:
        # ---- (c) update B priorities at pre-generated indices
        # fresh random indices for every call of every repetition (re-using them would time a
        # cache-warm tree: cpprb's update drops from ~50 to ~12 us that way)
        pre = [(ad.native_idx(rng.integers(0, cap, B)),
                ad.native_prio(np.abs(rng.standard_normal(B)) + 1e-3))
               for _ in range(n_ops * (REPS + 1))]
        cursor = [0]

        def update_loop(n):
            f = ad.update
            c = cursor[0]
            for i in range(c, c + n):
                f(*pre[i])
            cursor[0] = c + n

        update_loop(n_ops)  # warm-up (uses its own slice)
        out["update_us"] = stats([time_loop(update_loop, n_ops) for _ in range(REPS)])

        # ---- (d) training step: sample B, update the sampled indices
        n_steps = cfg["n_steps"]
        prios = [ad.native_prio(np.abs(rng.standard_normal(B)) + 1e-3) for _ in range(n_steps)]

        def step_loop(n):
            fs, fu = ad.sample, ad.update
            for i in range(n):
                _, idx, _w = fs()
                fu(idx, prios[i])

        step_loop(20)
        step_us = [time_loop(step_loop, n_steps) for _ in range(STEP_REPS)]
        out["step_us"] = stats(step_us)
        out["steps_per_s"] = stats([1e6 / u for u in step_us])

        _, idx, w = ad.sample()
        out["weights_type"] = f"{type(w).__module__}.{type(w).__name__}:{getattr(w, 'dtype', '')}"
        out["index_type"] = f"{type(idx).__module__}.{type(idx).__name__}:{getattr(idx, 'dtype', '')}"
    out["peak_rss_gb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
    print(json.dumps(out))


# --------------------------------------------------------------------------- correctness
def check_one(impl):
    """priorities [1,2,3,4] (and [2,4,6,8]); 100k draws -> freq vs p^a/sum; weights vs (p_i/p_min)^(-a*b)."""
    A = ADAPTERS[impl]
    res = {"impl": impl}
    for prio in ([1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0]):
        prio = np.array(prio)
        B = 1000
        ad = A(4, (3,), np.float32, 2, B)
        o = np.arange(12, dtype=np.float32).reshape(4, 3)
        ad.prefill_chunk(o, np.zeros((4, 2), np.float32), np.zeros(4, np.float32), o + 1,
                         np.zeros(4, np.float32), np.ones(4))
        if A.prioritized:
            ad.update(ad.native_idx(np.arange(4)), ad.native_prio(prio))
        counts = np.zeros(4)
        wsum = np.zeros(4)
        for _ in range(100):
            batch, idx, w = ad.sample()
            if idx is None:  # uniform buffers: recover index from obs
                ob = batch["obs"] if isinstance(batch, dict) else batch.observations.numpy()
                idx = (ob[:, 0] // 3).astype(int)
                w = np.ones(len(idx))
            idx = np.asarray(idx).astype(int).ravel()
            w = np.asarray(w, dtype=np.float64).ravel()
            counts += np.bincount(idx, minlength=4)
            np.add.at(wsum, idx, w)
        freq = counts / counts.sum()
        pa = prio ** ALPHA if A.prioritized else np.ones(4)
        exp_f = pa / pa.sum()
        exp_w = (pa / pa.min()) ** (-BETA)
        mean_w = wsum / np.maximum(counts, 1)
        key = "p" + "".join(str(int(x)) for x in prio)
        res[key] = {"freq": np.round(freq, 4).tolist(), "expected_freq": np.round(exp_f, 4).tolist(),
                    "max_abs_freq_err": round(float(np.abs(freq - exp_f).max()), 4),
                    "mean_weight": np.round(mean_w, 4).tolist(),
                    "expected_weight": np.round(exp_w, 4).tolist()}
    print(json.dumps(res))


# --------------------------------------------------------------------------- driver
def sub(args):
    env = dict(os.environ)
    if os.environ.get("MALLOC", "fixed") == "fixed":
        # Pin glibc's mmap threshold: otherwise its *dynamic* threshold decides per process whether
        # the ~0.9 MB gathered Atari batches are fresh mmaps (page-faulted on every call) or heap
        # memory, which swings Atari sample() by 2-3x independently of the implementation.
        env.setdefault("MALLOC_MMAP_THRESHOLD_", str(64 << 20))
        env.setdefault("MALLOC_TRIM_THRESHOLD_", str(256 << 20))
    r = subprocess.run([sys.executable, os.path.abspath(__file__), *args],
                       capture_output=True, text=True, env=env)
    lines = [l for l in r.stdout.splitlines() if l.startswith("{")]
    if r.returncode != 0 or not lines:
        return {"args": args, "error": r.stderr[-2000:]}
    return json.loads(lines[-1])


def fmt(s, k="median"):
    return f"{s[k]:.1f}" if s else "-"


def main():
    if len(sys.argv) >= 2 and sys.argv[1] == "one":
        run_one(sys.argv[2], sys.argv[3])
        return
    if len(sys.argv) >= 2 and sys.argv[1] == "checkone":
        check_one(sys.argv[2])
        return
    if len(sys.argv) >= 2 and sys.argv[1] == "check":
        out = [sub(["checkone", i]) for i in IMPLS + ["tianshou_nonorm"]]
        with open(os.path.join(os.environ.get("PERBENCH_OUT", os.getcwd()), "perbench_check.json"), "w") as f:
            json.dump(out, f, indent=1)
        for r in out:
            print(json.dumps(r))
        return
    impls = sys.argv[2].split(",") if len(sys.argv) > 2 else IMPLS
    scens = sys.argv[3].split(",") if len(sys.argv) > 3 else list(SCEN)
    results = []
    tag = os.environ.get("TAG", "run")
    for scen in scens:
        for impl in impls:
            r = sub(["one", impl, scen])
            results.append(r)
            print(json.dumps(r), flush=True)
            with open(os.path.join(os.environ.get("PERBENCH_OUT", os.getcwd()), f"perbench_{tag}.json"), "w") as f:
                json.dump(results, f, indent=1)
    print()
    print("| scenario | impl | add us/transition | sample us | update us | step us | steps/s |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        if "error" in r:
            print(f"| {r['args']} | ERROR | | | | | |")
            continue
        print(f"| {r['scenario']} (B={r['B']}) | {r['impl']} | {fmt(r['add_us'])} | {fmt(r['sample_us'])} | "
              f"{fmt(r.get('update_us'))} | {fmt(r.get('step_us'))} | "
              f"{fmt(r.get('steps_per_s')) if r.get('steps_per_s') else '-'} |")


if __name__ == "__main__":
    main()
