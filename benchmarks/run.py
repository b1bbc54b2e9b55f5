"""One benchmark runner for every script (SPEC.md section 6).

Runs `script` for every env id x seed x replay mode as subprocesses (a local pool of --workers), reads
each run's TensorBoard scalars, and writes to --out:
  runs/{run}/run.json  the run's provenance: exact command, git commit and dirty flag, versions of python,
                torch, gymnasium and the env packages, host, CPU count, device, start and end, exit code
  records/{run}.json  written the moment a run ends: the same provenance, wall-clock time, and what the
                tables need (evaluations, training returns, speeds); small, meant
                to be committed. A run with a record of exit code 0 is skipped when the same command is
                issued again, so a sweep can span several sessions; a run that died is resumed from the
                checkpoint it left in runs/ (when --extra asks for checkpoints: --checkpoint-frequency N,
                with --save-buffer to go on exactly), else started afresh.
  results.csv   one row per run: final evaluation return, env steps and gradient steps per second
                after learning starts, wall-clock seconds (and
                the first step at which the evaluation return reached --threshold)
  results.md    mean ± std over seeds per env and mode (and time per step relative to --ratio-to)
  curves.png    eval/episodic_return against env steps, mean over seeds with its 95% bootstrap interval
The three results files are rewritten each time a run ends.

Runs are queued seed by seed with the modes innermost, so with --workers 1 the variants are
interleaved in time, as speed comparisons need. `launch` is the only function that starts a run:
here (--backend local), as Ray tasks (--backend ray) or as Slurm jobs through submitit (--backend slurm);
--workers is then the number of runs in flight at once.

Example (the learning check of docs/results.md):
  python benchmarks/run.py --script maper_sac.py --env-ids Pendulum-v1 --modes uniform per maper \
      --seeds 1 2 3 --total-timesteps 20000 --out benchmarks/results/sac_pendulum \
      --extra="--train-frequency 1 --gradient-steps 1 --learning-starts 1000"
"""

import argparse
import csv
import json
import os
import platform
import shlex
import shutil
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from aggregate import curve_interval
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = Path(__file__).resolve().parents[1]

# a replay mode is a set of flags; the original algorithm with each sampler, MaCN alone, MaCN + PER, MaPER
MODES = {
    "uniform": "--replay uniform --model-heads none",
    "per": "--replay per --model-heads none",
    "macn": "--replay uniform --model-heads both",
    "macn-per": "--replay per --model-heads both",
    "maper": "--replay maper --model-heads both",
    "maper-reward": "--replay maper --model-heads reward",
    "maper-transition": "--replay maper --model-heads transition",
    "maper-fixed": "--replay maper --loss-weighting fixed",
    # Rainbow only: MaPER as the paper's own Rainbow code computes it (its linear heads, window-0 scales and
    # batch-broadcast reward error; docs/decisions.md)
    "maper-paper": "--replay maper --model-heads both --model-head linear --reward-error paper --no-loss-scale-cap",
    "lfiw": "--replay lfiw --model-heads none",  # LfIW (Sinha et al. 2020), SAC and TD3 only
    "macn-lfiw": "--replay lfiw --model-heads both",  # "MaCN with LfIW", Fig. 4(a)
    # reward shaping for the sparse-reward tasks (Table 2), SAC only
    "ce": "--replay uniform --model-heads none --reward-shaping ce",
    "maper-ce": "--replay maper --model-heads both --reward-shaping ce",
    "ie": "--replay uniform --model-heads none --reward-shaping ie",
    "maper-ie": "--replay maper --model-heads both --reward-shaping ie",
}


def run_subprocess(command: list, cwd: str, log: str, threads: int) -> int:
    """Run one training run to completion with `threads` CPU threads; stdout and stderr go to `log`."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    with open(log, "w") as f:
        return subprocess.run(command, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT).returncode


def threads_per_run(args) -> int:
    """--cpus-per-run, or this machine's cores shared out between the --workers runs at once."""
    return args.cpus_per_run or max(1, (os.cpu_count() or 1) // args.workers)


def start_backend(args, out: Path):
    """What `launch` needs to start runs on --backend: nothing (local), a Ray connection, a submitit executor."""
    if args.backend == "ray":
        import ray

        if args.ray_address:  # join a running cluster ("auto": the one this node belongs to)
            ray.init(address=args.ray_address, log_to_driver=False)
        else:  # a cluster of this machine alone; Ray would start its workers at nice 15, and a run beside
            os.environ.setdefault("RAY_worker_niceness", "0")  # other work would then crawl (measured: 15x)
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False,
                     object_store_memory=100 * 2**20)
        return ray.remote(run_subprocess)
    if args.backend == "slurm":
        import submitit

        executor = submitit.AutoExecutor(folder=out / "slurm", cluster=args.slurm_cluster)
        executor.update_parameters(timeout_min=args.slurm_time, cpus_per_task=threads_per_run(args),
                                   gpus_per_node=int(args.gpus_per_run), slurm_partition=args.slurm_partition,
                                   name="maper")
        return executor
    return None


def launch(backend, args, command: list, cwd: Path, log: Path, threads: int) -> int:
    """Run one training run to completion, here or on the cluster --backend names, and return its exit code.
    The only function that knows how a run is started; it blocks until the run has ended."""
    if args.backend == "ray":  # a task with the run's CPUs (and GPUs) reserved
        import ray

        task = backend.options(num_cpus=threads, num_gpus=args.gpus_per_run)
        return ray.get(task.remote(command, str(cwd), str(log), threads))
    if args.backend == "slurm":  # one Slurm job per run
        return backend.submit(run_subprocess, command, str(cwd), str(log), threads).result()
    return run_subprocess(command, str(cwd), str(log), threads)


def read_scalars(run_dir: Path) -> dict:
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def git_commit() -> str:
    """The commit the scripts ran from, with "+dirty" when tracked files other than benchmarks/results/ had
    uncommitted changes (a sweep rewrites its own reports there, which changes no run)."""
    def git(*a):
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    commit = git("rev-parse", "HEAD") or "unknown"
    return commit + ("+dirty" if git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!benchmarks/results") else "")


PACKAGES = ("torch", "gymnasium", "numpy", "pybullet", "pybullet_envs_gymnasium", "mujoco", "ale-py", "tyro")


def environment() -> dict:
    """Where the runs ran: versions of python and of the packages the scripts use, host, CPU, device."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    cuda = torch.cuda.is_available()
    return dict(python=platform.python_version(), packages={name: installed(name) for name in PACKAGES},
                host=socket.gethostname(), platform=platform.platform(), cpus=os.cpu_count(),
                device=torch.cuda.get_device_name(0) if cuda else "cpu")


# the learning signals a record keeps, thinned, so that a run can be read after its TensorBoard folder is gone
LEARNING_TAGS = ("losses/", "charts/xi_", "charts/clip_fraction", "charts/feature_variance", "charts/q_estimate",
                 "charts/is_weight_mean", "charts/beta")


def thinned(series: list, points: int = 100) -> list:
    """At most `points` (step, value) pairs: the means over consecutive, nearly equal chunks of the series,
    each at its chunk's last step, to 6 significant digits."""
    chunks = np.array_split(np.arange(len(series)), min(points, len(series))) if series else []
    return [[series[c[-1]][0], float(f"{np.mean([series[i][1] for i in c]):.6g}")] for c in chunks]


def summarise(run_dir: Path) -> dict:
    """What the results tables need from one run's TensorBoard scalars, and its learning signals thinned."""
    scalars = read_scalars(run_dir) if run_dir.exists() else {}
    last = lambda key: scalars[key][-1][1] if scalars.get(key) else None  # noqa: E731
    return dict(curve=scalars.get("eval/episodic_return", []), train_returns=scalars.get("charts/episodic_return", []),
                sps=last("charts/SPS"), gps=last("charts/gradient_steps_per_second"),
                learning={tag: thinned(values) for tag, values in sorted(scalars.items()) if tag.startswith(LEARNING_TAGS)})


def mean_std(values) -> str:
    values = [v for v in values if v is not None and np.isfinite(v)]
    if not values:
        return "n/a"
    return f"{np.mean(values):.1f} ± {np.std(values):.1f}" if len(values) > 1 else f"{values[0]:.1f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--script", required=True, help="e.g. maper_sac.py")
    parser.add_argument("--env-ids", nargs="+", required=True)
    parser.add_argument("--modes", nargs="+", default=["uniform", "per", "maper"], help=f"from {sorted(MODES)}")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--total-timesteps", type=int, required=True)
    parser.add_argument("--extra", default="", help="flags passed to every run, as one string")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="runs at once (1 for timings)")
    parser.add_argument("--ratio-to", default=None, help="report time per step relative to this mode")
    parser.add_argument("--out", type=Path, required=True, help="folder for runs/, logs/ and the results")
    parser.add_argument("--threshold", type=float, default=None,
                        help="also report the first env step at which eval/episodic_return reached this")
    parser.add_argument("--report-only", action="store_true", help="read the runs already in --out, run nothing")
    parser.add_argument("--backend", choices=["local", "ray", "slurm"], default="local",
                        help="where runs go: subprocesses here (local), Ray tasks, or Slurm jobs through submitit. "
                             "On a cluster --out and this repository must be at the same path on every node")
    parser.add_argument("--ray-address", default=None,
                        help="Ray: the cluster to join ('auto': the one this node is part of); default: start one here")
    parser.add_argument("--cpus-per-run", type=int, default=None,
                        help="CPU threads (and reserved cores) per run; default: the cores here / --workers")
    parser.add_argument("--gpus-per-run", type=float, default=0, help="Ray and Slurm: GPUs reserved per run")
    parser.add_argument("--slurm-partition", default=None)
    parser.add_argument("--slurm-time", type=int, default=24 * 60, help="Slurm: minutes per job")
    parser.add_argument("--slurm-cluster", default="slurm", choices=["slurm", "local"],
                        help="local: submitit's local executor, the same jobs as subprocesses here (for tests)")
    parser.add_argument("--retries", type=int, default=0, help="times a failed run is started again (from its "
                        "checkpoint when it left one) before it is recorded as failed")
    parser.add_argument("--delete-checkpoints", action="store_true",
                        help="remove a run's checkpoint once the run has finished (checkpoints kept only to survive "
                             "interruptions, e.g. Rainbow's 0.7 GB with --save-buffer)")
    args = parser.parse_args()
    unknown = [m for m in args.modes if m not in MODES]
    if unknown:
        parser.error(f"unknown modes {unknown}; choose from {sorted(MODES)}")
    if args.ratio_to and args.ratio_to not in args.modes:
        parser.error(f"--ratio-to {args.ratio_to} is not one of --modes")
    script = ROOT / args.script
    if not script.exists():
        parser.error(f"no script {script}")

    out = args.out.resolve()
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "records").mkdir(exist_ok=True)
    runs = []  # seeds outer, modes inner: interleaved in time
    for env_id in args.env_ids:
        for seed in args.seeds:
            for mode in args.modes:
                name = f"{env_id.replace('/', '_')}__{mode}__{seed}"
                command = [sys.executable, str(script), "--env-id", env_id, "--seed", str(seed),
                           "--total-timesteps", str(args.total_timesteps), "--run-name", name,
                           *shlex.split(MODES[mode]), *shlex.split(args.extra)]
                runs.append(dict(env_id=env_id, mode=mode, seed=seed, name=name, command=command))

    # a run's record: the results of a finished run (from an earlier invocation too)
    old_times = {}  # folders from before records existed: wall-clock times from their results.csv
    if args.report_only and (out / "results.csv").exists():
        with open(out / "results.csv") as f:
            old_times = {(r["env_id"], r["mode"], r["seed"]): r["wall_s"] for r in csv.DictReader(f)}

    def load_record(run):
        path = out / "records" / f"{run['name']}.json"
        if path.exists():
            run.update({k: v for k, v in json.loads(path.read_text()).items() if k != "command"})
        elif args.report_only and (out / "runs" / run["name"]).exists():
            wall_s = old_times.get((run["env_id"], run["mode"], str(run["seed"]))) or None
            run.update(summarise(out / "runs" / run["name"]), returncode=0, wall_s=wall_s)
        return run.get("returncode") == 0

    lock = threading.Lock()

    def run_one(run):
        start = time.time()
        saved = out / "runs" / run["name"] / f"{script.stem}.pt"  # the checkpoint a died run left, if any
        for attempt in range(1, args.retries + 2):  # a failed run is tried again, from its checkpoint if it left one
            command, resumed_from = run["command"], None
            if saved.exists():
                command = [*command, "--resume", str(saved)]
                resumed_from = torch.load(saved, map_location="cpu", weights_only=True).get("global_step")
            else:
                shutil.rmtree(out / "runs" / run["name"], ignore_errors=True)  # what a died run left
            threads = threads_per_run(args)  # no oversubscribed cores
            code = launch(backend, args, command, out, out / "logs" / f"{run['name']}.log", threads)
            if code == 0:
                break
        run.update(summarise(out / "runs" / run["name"]), wall_s=time.time() - start, returncode=code)
        if code == 0 and args.delete_checkpoints:
            saved.unlink(missing_ok=True)
        stamp = lambda t: time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t))  # noqa: E731
        provenance = dict(command=shlex.join(command), commit=commit.removesuffix("+dirty"), dirty=commit.endswith("+dirty"),
                          **where, start=stamp(start), end=stamp(time.time()), returncode=code, resumed_from=resumed_from,
                          attempts=attempt)
        if (out / "runs" / run["name"]).is_dir():  # the run's own folder: run.json beside its logs
            (out / "runs" / run["name"] / "run.json").write_text(json.dumps(provenance, indent=1))
        record = dict(env_id=run["env_id"], mode=run["mode"], seed=run["seed"], **provenance,
                      **{k: run[k] for k in ("wall_s", "sps", "gps", "curve", "train_returns", "learning")})
        run.update(commit=provenance["commit"], dirty=provenance["dirty"])
        path = out / "records" / f"{run['name']}.json"
        path.with_suffix(".tmp").write_text(json.dumps(record))
        path.with_suffix(".tmp").replace(path)  # a record is whole or absent
        print(f"{run['name']}: exit {code} after {run['wall_s']:.0f} s", flush=True)
        with lock:
            report(args, out, runs)
        return run

    done = [run for run in runs if load_record(run)]
    if not args.report_only:
        todo = [run for run in runs if run not in done]
        commit, where = git_commit(), environment()
        print(f"{len(runs)} runs, {len(done)} already done, {len(todo)} to run, {args.workers} at a time, into {out}",
              flush=True)
        backend = start_backend(args, out) if todo else None
        with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
            list(pool.map(run_one, todo))
    report(args, out, runs)


def report(args, out: Path, runs: list):
    """results.csv, results.md and curves.png from the runs that have results so far."""
    runs = [run for run in runs if "returncode" in run]
    for run in runs:
        run["final_eval"] = run["curve"][-1][1] if run["curve"] else None
        reached = [step for step, value in run["curve"] if args.threshold is not None and value >= args.threshold]
        run["steps_to_threshold"] = reached[0] if reached else None

    columns = ["env_id", "mode", "seed", "final_eval", "steps_to_threshold", "sps", "gps", "wall_s", "returncode", "commit",
               "dirty"]
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(runs)

    command = "python benchmarks/run.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    threshold = args.threshold is not None
    lines = [f"`{command}`", "", "| env | mode | seeds | final eval return |"
             + (f" steps to {args.threshold:g} |" if threshold else "")
             + " env steps/s after learning starts | gradient steps/s |"
             + (f" time per env step / {args.ratio_to} | time per gradient step / {args.ratio_to} |"
                if args.ratio_to else ""),
             "|---|---|---|---|---|---|" + "---|" * (threshold + 2 * bool(args.ratio_to))]
    def speeds(env_id, mode, key):
        return [r[key] for r in runs if r["env_id"] == env_id and r["mode"] == mode and r[key]]

    for env_id in args.env_ids:
        for mode in args.modes:
            group = [r for r in runs if r["env_id"] == env_id and r["mode"] == mode]
            row = f"| {env_id} | {mode} | {sum(r['returncode'] == 0 for r in group)}/{len(group)} | "
            row += f"{mean_std([r['final_eval'] for r in group])} |"
            if threshold:  # runs that never reached it are left out of the mean and counted
                reached = [r["steps_to_threshold"] for r in group if r["steps_to_threshold"] is not None]
                row += f" {mean_std(reached)} ({len(reached)}/{len(group)} reached) |"
            row += f" {mean_std(speeds(env_id, mode, 'sps'))} | {mean_std(speeds(env_id, mode, 'gps'))} |"
            for key in ("sps", "gps") if args.ratio_to else ():  # time ratio = inverse speed ratio
                base, mine = speeds(env_id, args.ratio_to, key), speeds(env_id, mode, key)
                row += f" {np.mean(base) / np.mean(mine):.3f} |" if base and mine else " n/a |"
            lines.append(row)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    if not any(r["curve"] for r in runs):
        return
    fig, axes = plt.subplots(1, len(args.env_ids), figsize=(5 * len(args.env_ids), 3.6), squeeze=False)
    for ax, env_id in zip(axes[0], args.env_ids):
        for mode in args.modes:
            curves = [r["curve"] for r in runs if r["env_id"] == env_id and r["mode"] == mode and r["curve"]]
            if not curves:
                continue
            length = min(len(c) for c in curves)
            steps = np.array([s for s, _ in curves[0][:length]])
            values = np.array([[v for _, v in c[:length]] for c in curves])
            mean, low, high = curve_interval(values)
            ax.plot(steps, mean, label=f"{mode} ({len(values)} seeds)")
            ax.fill_between(steps, low, high, alpha=0.2)
        ax.set(title=env_id, xlabel="environment steps", ylabel="eval/episodic_return")
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)


if __name__ == "__main__":
    main()
