"""One benchmark runner for every script (docs/benchmarks.md).

Runs `script` for every env id x seed x replay mode as subprocesses (a local pool of --workers), reads
each run's TensorBoard scalars, and writes to --out:
  runs/{run}/run.json  the run's provenance: exact command, git commit and dirty flag, versions of python,
                torch, gymnasium and the env packages, host, CPU count and device of the machine the run ran
                on (measured there, on a cluster too), start and end, exit code, status, attempts
  records/{run}.json  written the moment a run ends: the same provenance, wall-clock time, and what the
                tables need (evaluations with their episode lengths and forward distances, training returns,
                speeds); small, meant to be committed
  results.csv   one row per run: final evaluation return, env steps and gradient steps per second
                after learning starts, wall-clock seconds (and
                the first step at which the evaluation return reached --threshold)
  results.md    mean ± std over seeds per env and mode (and time per step relative to --ratio-to)
  curves.png    eval/episodic_return against env steps, mean over seeds with its 95% bootstrap interval
The three results files are rewritten each time a run ends.

Issued again, the same command skips every run that has a record of exit code 0 and resumes a run that
died from the checkpoint it left in runs/ (when --extra asks for checkpoints: --checkpoint-frequency N,
with --save-buffer to go on exactly), else starts it afresh; so a sweep can span several sessions. A record
counts only for the command that made it: a run whose record (or folder) was made with other flags, another
script or another budget is refused at start-up with the differences named (--rerun-changed runs it again
with today's flags instead). Only flags that cannot change a result are not compared (SAFE_TO_CHANGE).

Failures and signals. A run that fails (a non-zero exit, a cluster job that timed out, was pre-empted or
lost its node) is tried again --retries times, from its last good checkpoint ({script}.pt; the state at an
error is kept apart in {script}.error.pt), and then recorded as failed; the sweep goes on and always ends
with its report. SIGTERM, SIGINT (Ctrl-C) or SIGHUP to this driver reaches every run in flight as one
SIGTERM: each writes its checkpoint and stops; they are recorded as interrupted (not retried), the report is
written, and the driver exits with 128 + the signal's number. A lock in --out refuses a second driver on the
same folder, and a lock per run refuses to touch a run that a process left by a killed driver still writes.

Runs are queued seed by seed with the modes innermost, so with --workers 1 the variants are
interleaved in time, as speed comparisons need. `launch` is the only function that starts a run:
here (--backend local), as Ray tasks (--backend ray) or as Slurm jobs through submitit (--backend slurm);
--workers is then the number of runs in flight at once. On Slurm, --signal-delay seconds before a job's
time limit the job gets the cluster's warning, which its run receives as SIGTERM, so that it checkpoints.

Example (the learning check of docs/results.md):
  python benchmarks/run.py --script maper_sac.py --env-ids Pendulum-v1 --modes uniform per maper \
      --seeds 1 2 3 --total-timesteps 20000 --out benchmarks/results/sac_pendulum \
      --extra="--train-frequency 1 --gradient-steps 1 --learning-starts 1000"
"""

import argparse
import contextlib
import csv
import fcntl
import io
import json
import os
import platform
import shlex
import shutil
import signal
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
sys.path.insert(0, str(ROOT))
from common.checkpoint import CheckpointError, previous_path, verified_step  # noqa: E402

# a replay mode is a set of flags; the original algorithm with each sampler, MaCN alone, MaCN + PER, MaPER
MODES = {
    "uniform": "--replay uniform --model-heads none",
    "per": "--replay per --model-heads none",
    "macn": "--replay uniform --model-heads both",
    "macn-per": "--replay per --model-heads both",
    # PER with the squared TD error as its priority, as the paper's own SAC/TD3 code has it (SAC, TD3, MBPO)
    "per-squared": "--replay per --model-heads none --per-priority squared",
    "maper": "--replay maper --model-heads both",
    # ours, not the paper's (SAC, TD3: their alpha 0.7): MaPER with alpha halved, (delta^2)^0.35 = |delta|^0.7, so that
    # with the model errors at zero it samples as `per` does (docs/decisions.md)
    "maper-flat": "--replay maper --model-heads both --per-alpha 0.35",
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


# the flags of a run that a record is not matched on: they change how a run is kept and watched, never what
# it computes (the scripts' RUN_CONTROL less the budget and the evaluation, which change the tables)
SAFE_TO_CHANGE = {"--checkpoint-frequency", "--save-buffer", "--no-save-buffer", "--save-model", "--no-save-model",
                  "--resume", "--track", "--no-track", "--wandb-project-name", "--wandb-entity", "--capture-video",
                  "--no-capture-video"}
# what a run is asked to stop by: Ctrl-C, a pre-emption, a hang-up, and the cluster's warning before a time limit
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR2)
# the exit codes of a run that stopped on a signal: it checkpointed and exited, or the signal came during its start-up,
# before its handler was installed, and killed it (Popen's -N)
INTERRUPTED = {128 + signal.SIGINT, 128 + signal.SIGTERM, -signal.SIGINT, -signal.SIGTERM}


def flags_of(command) -> dict:
    """What a record is matched on: the script's name and {flag: [values]} of a run's command (a list, or the
    string a record keeps), without the Python that ran it, the script's folder, or SAFE_TO_CHANGE."""
    tokens = shlex.split(command) if isinstance(command, str) else [str(t) for t in command]
    start = next(i for i, t in enumerate(tokens) if t.endswith(".py"))
    flags, key = {"script": [Path(tokens[start]).name]}, None
    for token in tokens[start + 1:]:
        if token.startswith("--"):
            key, _, value = token.partition("=")
            flags[key] = [value] if value else []
        elif key is not None:
            flags[key].append(token)
    return {k: v for k, v in flags.items() if k not in SAFE_TO_CHANGE}


def differences(saved, command) -> list:
    """The flags in which `saved` (a record's command) differs from `command`, e.g. "--total-timesteps 1000 (now
    2000)"; empty when they are the same run."""
    a, b = flags_of(saved), flags_of(command)
    shown = lambda k, v: f"{k} absent" if v is None else " ".join(v) if k == "script" else " ".join([k, *v])  # noqa: E731
    return [f"{shown(k, a.get(k))} (now {shown(k, b.get(k))})" for k in sorted(a.keys() | b.keys())
            if a.get(k) != b.get(k)]


def run_subprocess(command: list, cwd: str, log: str, threads: int, running: dict = None, stopping=None,
                   lock_fd: int = None) -> dict:
    """Run one training run to completion with `threads` CPU threads (stdout and stderr appended to `log`) and
    return its exit code and the machine it ran on. This is also what a Ray task or a Slurm job runs: there, a
    stop signal to the job (SIGTERM, SIGINT, SIGHUP, or SIGUSR2, the warning Slurm and submitit send before the
    time limit) or Ray's cancel reaches the run as SIGTERM, and the run checkpoints and exits before it is
    killed. Here, `running` holds the process while it runs, for the driver's own signal handler, and a run
    that starts after the driver was stopped (`stopping`, an Event, is set) is stopped at once; `lock_fd`, the
    run's lock, is held by the run too, so that it stays locked while the run lives, driver or not."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    with open(log, "a") as f:
        process = subprocess.Popen(command, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                   pass_fds=() if lock_fd is None else (lock_fd,))

    def stop(*_):
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)

    if running is not None:  # first in `running`, then the check: the driver's handler sets `stopping` first,
        running[process.pid] = process  # then signals what is in `running`, so one of the two reaches this run
        if stopping is not None and stopping.is_set():
            stop()
    job = threading.current_thread() is threading.main_thread()  # a job's or task's own process, not the driver's
    previous = {s: signal.signal(s, stop) for s in STOP_SIGNALS} if job else {}
    try:
        while True:  # in short waits: Ray's cancel raises KeyboardInterrupt in this thread only between bytecodes,
            try:  # so a wait blocked in the kernel (process.wait() with no timeout) would never see it
                code = process.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                continue
            except KeyboardInterrupt:  # Ray's cancel: stop the run, and wait for its checkpoint
                stop()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if running is not None:
            running.pop(process.pid, None)
    return dict(returncode=code, where=environment(gpu="--no-cuda" not in command))


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask: taskset, a Slurm job's cgroup), not the machine's."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def threads_per_run(args) -> int:
    """--cpus-per-run, or the CPUs this process may use shared out between the --workers runs at once."""
    return args.cpus_per_run or max(1, usable_cpus() // args.workers)


def start_backend(args, out: Path):
    """What `launch` needs to start runs on --backend: nothing (local), a Ray connection, a submitit executor."""
    if args.backend == "ray":
        import ray

        if args.ray_address:  # join a running cluster ("auto": the one this node belongs to)
            ray.init(address=args.ray_address, log_to_driver=False)
        else:  # a cluster of this machine alone; Ray would start its workers at nice 15, and a run beside
            os.environ.setdefault("RAY_worker_niceness", "0")  # other work would then crawl (measured: 15x)
            ray.init(num_cpus=usable_cpus(), include_dashboard=False, log_to_driver=False,
                     object_store_memory=100 * 2**20)
        # no retries by Ray itself: they would start the command again from step 0; run.py retries from the checkpoint
        return ray.remote(max_retries=0)(run_subprocess)
    if args.backend == "slurm":
        import submitit

        if args.slurm_cluster == "local":  # the same jobs as subprocesses of submitit's controller here (for tests)
            executor = submitit.LocalExecutor(folder=out / "slurm")
            executor.update_parameters(timeout_min=args.slurm_time, signal_delay_s=args.signal_delay,
                                       gpus_per_node=int(args.gpus_per_run))
        else:
            executor = submitit.AutoExecutor(folder=out / "slurm", cluster="slurm")
            executor.update_parameters(timeout_min=args.slurm_time, cpus_per_task=threads_per_run(args),
                                       gpus_per_node=int(args.gpus_per_run), slurm_partition=args.slurm_partition,
                                       slurm_signal_delay_s=args.signal_delay, name="maper")
        return executor
    return None


def launch(backend, args, command: list, cwd: Path, log: Path, threads: int, handles: dict, name: str,
           lock_fd: int) -> dict:
    """Run one training run to completion, here or on the cluster --backend names, and return its exit code and
    the machine it ran on. The only function that knows how a run is started; it blocks until the run has ended,
    and raises when the cluster lost it (a job that timed out or was cancelled, a dead node or worker). While it
    runs, handles[name] is what `stop_handles` needs to ask it to stop."""
    try:
        if args.backend == "ray":  # a task with the run's CPUs (and GPUs) reserved
            import ray

            task = backend.options(num_cpus=threads, num_gpus=args.gpus_per_run)
            handles[name] = task.remote(command, str(cwd), str(log), threads)
            return ray.get(handles[name])
        if args.backend == "slurm":  # one Slurm job per run
            handles[name] = backend.submit(run_subprocess, command, str(cwd), str(log), threads)
            return handles[name].result()
        handles[name] = "local"  # reached through `running`
        return run_subprocess(command, str(cwd), str(log), threads, handles["running"], handles["stopping"], lock_fd)
    finally:
        handles.pop(name, None)


def stop_handles(args, handles: dict) -> None:
    """Ask every run in flight to checkpoint and stop: SIGTERM to each local run; to each Slurm job the same
    signal (it reaches the run through run_subprocess); Ray's cancel to each task."""
    handles["stopping"].set()
    for process in list(handles["running"].values()):
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    for name, handle in list(handles.items()):
        if name in ("running", "stopping") or handle == "local":
            continue
        try:
            if args.backend == "ray":
                import ray

                ray.cancel(handle)
            elif args.slurm_cluster == "local":  # submitit's local controller forwards SIGTERM to its job
                handle._process.send_signal(signal.SIGTERM)
            else:
                subprocess.run(["scancel", "--signal=TERM", handle.job_id], check=False)
        except Exception as e:  # a job that has just ended
            print(f"run.py: could not signal {name}: {type(e).__name__}: {e}", flush=True)


def hold_lock(path: Path, what: str):
    """Take the lock file at `path` (open file, exclusive flock) or return None when a live process holds it;
    the file then names that process. The lock goes with the last process that holds the open file."""
    f = open(path, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        return None
    f.seek(0)
    f.truncate()
    line = f"{what}: pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n"
    with contextlib.suppress(OSError):  # a full disk: the lock holds all the same, without the line naming its holder
        os.write(f.fileno(), line.encode())  # unbuffered: nothing left to fail again when the file is closed
    return f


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


def environment(packages: tuple = PACKAGES, gpu: bool = True) -> dict:
    """Where the runs ran: versions of python and of the packages the scripts use, host, CPU, and the device the run
    used (its GPU's name, or "cpu" when there is none or the run was given --no-cuda)."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    cuda = torch.cuda.is_available()
    return dict(python=platform.python_version(), packages={name: installed(name) for name in packages},
                host=socket.gethostname(), platform=platform.platform(), cpus=os.cpu_count(), cpu_model=cpu_model(),
                device=torch.cuda.get_device_name(0) if cuda and gpu else "cpu")


def cpu_model() -> str:
    """The CPU's name and family/model numbers from /proc/cpuinfo ("AMD EPYC (family 23, model 1)"), or what
    platform knows elsewhere: machines of one name differ (a run's speed by up to 2.5x, its floats in the last bits)."""
    try:
        info = dict(line.split(":", 1) for line in Path("/proc/cpuinfo").read_text().splitlines()[:30] if ":" in line)
    except OSError:
        return platform.processor() or "unknown"
    info = {k.strip(): v.strip() for k, v in info.items()}
    return f"{info.get('model name', 'unknown')} (family {info.get('cpu family', '?')}, model {info.get('model', '?')})"


# the learning signals a record keeps, thinned, so that a run can be read after its TensorBoard folder is gone
LEARNING_TAGS = ("losses/", "charts/xi_", "charts/clip_fraction", "charts/feature_variance", "charts/q_estimate",
                 "charts/is_weight_mean", "charts/beta", "eval/q_estimate", "eval/discounted_return")
# what a run's parts cost, kept whole: maper_mbpo.py's time/{part}_s, one value an epoch (timing() adds its SAC updates
# per second, logged at the same steps)
TIMING_TAGS = ("time/",)


def thinned(series: list, points: int = 100) -> list:
    """At most `points` (step, value) pairs: the means over consecutive, nearly equal chunks of the series,
    each at its chunk's last step, to 6 significant digits."""
    chunks = np.array_split(np.arange(len(series)), min(points, len(series))) if series else []
    return [[series[c[-1]][0], float(f"{np.mean([series[i][1] for i in c]):.6g}")] for c in chunks]


def summarise(run_dir: Path) -> dict:
    """What the results tables need from one run's TensorBoard scalars, and its learning signals thinned."""
    scalars = read_scalars(run_dir) if run_dir.exists() else {}
    last = lambda key: scalars[key][-1][1] if scalars.get(key) else None  # noqa: E731
    return dict(curve=scalars.get("eval/episodic_return", []), eval_lengths=scalars.get("eval/episode_length", []),
                eval_forward=scalars.get("eval/forward_distance", []), train_returns=scalars.get("charts/episodic_return", []),
                sps=last("charts/SPS"), gps=last("charts/gradient_steps_per_second"),
                learning={tag: thinned(values) for tag, values in sorted(scalars.items()) if tag.startswith(LEARNING_TAGS)},
                timing=timing(scalars))


def timing(scalars: dict) -> dict:
    """The TIMING_TAGS series of a run whose script logs them (MBPO's), with its SAC updates per second; {} else."""
    kept = {tag: values for tag, values in sorted(scalars.items()) if tag.startswith(TIMING_TAGS)}
    if kept and "charts/gradient_steps_per_second" in scalars:
        kept["charts/gradient_steps_per_second"] = scalars["charts/gradient_steps_per_second"]
    return kept


def mean_std(values) -> str:
    values = [v for v in values if v is not None and np.isfinite(v)]
    if not values:
        return "n/a"
    return f"{np.mean(values):.1f} ± {np.std(values):.1f}" if len(values) > 1 else f"{values[0]:.1f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--script", help="e.g. maper_sac.py (required, but with --report-only: see there)")
    parser.add_argument("--env-ids", nargs="+", help="(required, but with --report-only)")
    parser.add_argument("--modes", nargs="+", default=None, help=f"from {sorted(MODES)}; default: uniform per maper")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default: 1 2 3")
    parser.add_argument("--total-timesteps", type=int, help="(required, but with --report-only)")
    parser.add_argument("--extra", default="", help="flags passed to every run, as one string")
    parser.add_argument("--workers", type=int, default=usable_cpus(),
                        help="runs at once (1 for timings); default: the CPUs this process may run on")
    parser.add_argument("--ratio-to", default=None, help="report time per step relative to this mode")
    parser.add_argument("--out", type=Path, required=True, help="folder for runs/, logs/ and the results")
    parser.add_argument("--threshold", type=float, default=None,
                        help="also report the first env step at which eval/episodic_return reached this")
    parser.add_argument("--report-only", action="store_true",
                        help="read the runs already in --out, run nothing; without --script, --env-ids and "
                             "--total-timesteps, report every record in --out as the command that made it (one script "
                             "and budget), narrowed by --modes and --seeds when given")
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
    parser.add_argument("--signal-delay", type=int, default=120,
                        help="Slurm: seconds before a job's time limit at which its run is told to checkpoint and stop "
                             "(the job is then retried from that checkpoint)")
    parser.add_argument("--slurm-cluster", default="slurm", choices=["slurm", "local"],
                        help="local: submitit's local executor, the same jobs as subprocesses here (for tests)")
    parser.add_argument("--retries", type=int, default=0, help="times a failed run is started again (from its "
                        "checkpoint when it left one) before it is recorded as failed")
    parser.add_argument("--max-runs", type=int, default=None,
                        help="start only the first N of the runs still to do (seeds outer, modes inner), e.g. what fits "
                             "a work period that ends every process it started; issued again, the sweep goes on with the "
                             "next N")
    parser.add_argument("--rerun-changed", action="store_true",
                        help="run again (afresh, the old record and folder deleted) every run whose record or folder was "
                             "made with another command; without it such a sweep is refused")
    parser.add_argument("--delete-checkpoints", action="store_true",
                        help="remove a run's checkpoint once the run has finished (checkpoints kept only to survive "
                             "interruptions, e.g. Rainbow's 0.7 GB with --save-buffer)")
    args = parser.parse_args()
    from_records = None in (args.script, args.env_ids, args.total_timesteps)
    if from_records and not args.report_only:
        parser.error("the following arguments are required: --script, --env-ids, --total-timesteps (--report-only "
                     "alone reads them from the records in --out)")
    recorded = []
    if from_records:  # the runs are the records' own commands
        recorded = [json.loads(p.read_text()) for p in sorted((args.out / "records").glob("*.json"))]
        recorded = [r for r in recorded if (args.modes is None or r["mode"] in args.modes)
                    and (args.seeds is None or int(r["seed"]) in args.seeds)]
        if not recorded:
            parser.error(f"no records in {args.out / 'records'} to report (of --modes and --seeds, where given)")
        kinds = {(flags_of(r["command"])["script"][0], tuple(flags_of(r["command"]).get("--total-timesteps", [])))
                 for r in recorded}
        if len(kinds) > 1:
            parser.error(f"the records in {args.out / 'records'} were made by {len(kinds)} commands (script, budget: "
                         f"{sorted(kinds)}); give --script, --env-ids and --total-timesteps, or --modes")
        args.script, args.total_timesteps = kinds.pop()[0], None
        args.env_ids = sorted({r["env_id"] for r in recorded})
        order = lambda m: list(MODES).index(m) if m in MODES else len(MODES)  # noqa: E731 (a peer's, e.g. sb3: refused below)
        args.modes = args.modes or sorted({r["mode"] for r in recorded}, key=order)
        args.seeds = args.seeds or sorted({int(r["seed"]) for r in recorded})
    args.modes, args.seeds = args.modes or ["uniform", "per", "maper"], args.seeds or [1, 2, 3]
    unknown = [m for m in args.modes if m not in MODES]
    if unknown:
        parser.error(f"unknown modes {unknown}; choose from {sorted(MODES)}")
    if args.ratio_to and args.ratio_to not in args.modes:
        parser.error(f"--ratio-to {args.ratio_to} is not one of --modes")
    if args.report_only and args.rerun_changed:
        parser.error("--rerun-changed runs the changed runs again and --report-only runs nothing: give one or the other")
    script = ROOT / args.script
    if not script.exists():
        parser.error(f"no script {script}")

    if args.max_runs is not None and args.max_runs <= 0:
        parser.error(f"--max-runs must be positive (got {args.max_runs})")
    if args.max_runs is not None and args.report_only:
        parser.error("--max-runs limits the runs started and --report-only starts none: give one or the other")
    if args.total_timesteps is not None and args.total_timesteps <= 0:
        parser.error(f"--total-timesteps must be positive (got {args.total_timesteps})")
    out = args.out.resolve()
    writable = can_write(out)
    if not writable and not args.report_only:
        parser.error(f"--out {out}: cannot write there ({writable.reason})")
    if writable:
        (out / "logs").mkdir(parents=True, exist_ok=True)
        (out / "records").mkdir(exist_ok=True)
        (out / "locks").mkdir(exist_ok=True)
    runs = []  # seeds outer, modes inner: interleaved in time
    for r in recorded:  # --report-only of the records as they are: each run's command is its record's
        name = f"{r['env_id'].replace('/', '_')}__{r['mode']}__{r['seed']}"
        runs.append(dict(env_id=r["env_id"], mode=r["mode"], seed=int(r["seed"]), name=name,
                         command=shlex.split(r["command"])))
    for env_id in args.env_ids if not from_records else ():
        for seed in args.seeds:
            for mode in args.modes:
                name = f"{env_id.replace('/', '_')}__{mode}__{seed}"
                command = [sys.executable, str(script), "--env-id", env_id, "--seed", str(seed),
                           "--total-timesteps", str(args.total_timesteps), "--run-name", name,
                           *shlex.split(MODES[mode]), *shlex.split(args.extra)]
                runs.append(dict(env_id=env_id, mode=mode, seed=seed, name=name, command=command))

    # one driver per folder; a report alone is written only while no driver writes the same files
    if not writable:  # --report-only of a folder that cannot be written: the report is printed, nothing is written
        print(f"run.py: {out} cannot be written ({writable.reason}): this report is printed, not written", flush=True)
        folder_lock, write = True, False
    else:
        folder_lock, write = hold_lock(out / ".run.lock", "run.py" + " --report-only" * args.report_only), True
    if folder_lock is None:
        holder = (out / ".run.lock").read_text().strip()
        if not args.report_only:
            sys.exit(f"run.py: error: another run.py is running a sweep into {out} ({holder}); wait for it to end, "
                     "or stop it (its runs checkpoint)")
        print(f"run.py: a sweep is running into {out} ({holder}): this report is printed, not written (that sweep "
              "rewrites the folder's report each time one of its runs ends)", flush=True)
        write = False

    # a record (or the run.json of a run's folder) counts only for the command that made it
    changed = {}
    for run in runs:
        for path in (out / "records" / f"{run['name']}.json", out / "runs" / run["name"] / "run.json"):
            try:
                saved = json.loads(path.read_text())["command"] if path.exists() else None
            except (ValueError, KeyError):
                saved = None  # a half-written run.json of a run killed at its start: nothing to compare
            if saved is not None and differences(saved, run["command"]):
                changed[run["name"]] = differences(saved, run["command"])
                break
    if changed and not args.rerun_changed:
        listed = "\n".join(f"  {name}: {'; '.join(d)}" for name, d in list(changed.items())[:10])
        more = f"\n  ... and {len(changed) - 10} more" if len(changed) > 10 else ""
        sys.exit(f"run.py: error: {len(changed)} of these runs in {out} were made with another command:\n{listed}{more}\n"
                 "issue the sweep with the flags that made them, give another --out, or add --rerun-changed to run "
                 "them again with these flags")
    if changed and not args.report_only:
        for name in changed:
            (out / "records" / f"{name}.json").unlink(missing_ok=True)
            shutil.rmtree(out / "runs" / name, ignore_errors=True)
        print(f"--rerun-changed: {len(changed)} runs made with another command will run again: {', '.join(changed)}")

    # a run's record: the results of a run that has ended (from an earlier invocation too); a run without one has not
    # finished (it runs, was killed, or has not started), whatever its folder holds
    old_results = set()  # folders from before records existed: the finished runs their results.csv holds
    if args.report_only and (out / "results.csv").exists():
        with open(out / "results.csv") as f:
            rows = list(csv.DictReader(f))
        old_results = {(r["env_id"], r["mode"], r["seed"]) for r in rows if r.get("returncode", "0") == "0"
                       and r.get("status", "finished") == "finished"}

    def load_record(run):
        path = out / "records" / f"{run['name']}.json"
        if path.exists():
            run.update({k: v for k, v in json.loads(path.read_text()).items() if k != "command"})
        return finished(run)

    lock = threading.Lock()
    # the runs in flight: local processes by pid, cluster jobs and tasks by run name; set once the driver is stopped
    handles = dict(running={}, stopping=threading.Event())
    stopped = []  # the signal this driver was stopped by, if any

    def stop(signum, frame):
        if not stopped:
            print(f"run.py: {signal.Signals(signum).name}: asking the runs in flight to checkpoint and stop; no new runs "
                  "start; the report follows", flush=True)
            stopped.append(signum)
        stop_handles(args, handles)

    def run_one(run):
        if stopped:
            return run  # not started: no record, the re-issued sweep runs it
        run_lock = hold_lock(out / "locks" / f"{run['name']}.lock", f"run.py driving {run['name']}")
        if run_lock is None:
            print(f"{run['name']}: not run: {(out / 'locks' / (run['name'] + '.lock')).read_text().strip()} left a "
                  "process that still writes it (`fuser` on the lock names it); stop that process first", flush=True)
            return run
        start = time.time()
        saved = out / "runs" / run["name"] / f"{script.stem}.pt"  # the last good checkpoint of a died run, if any
        log = out / "logs" / f"{run['name']}.log"  # every attempt's output, each after a line naming it
        where, failure, command, resumed_from = {}, None, run["command"], None
        # the time of the driver calls before this one, from their record (interrupted or failed), if they left one
        earlier_s = (run.get("run_wall_s") or run.get("wall_s")) if "returncode" in run else None
        attempt_s, went_on = [], None  # this call's attempts, each from its start to its end; where the first began
        with run_lock:
            for attempt in range(1, args.retries + 2):  # a failed run is tried again, from its last good checkpoint
                command = run["command"]
                try:
                    resume, resumed_from = resume_point(run["name"], saved)
                except OSError as e:  # the checkpoint may be good: nothing is touched, and the attempt has failed
                    code, failure = None, f"cannot check the checkpoint {saved} now ({type(e).__name__}: {e})"
                    print(f"{run['name']}: attempt {attempt}: {failure}", flush=True)
                    continue
                went_on = resumed_from if attempt == 1 else went_on
                if resume is not None:
                    command = [*command, "--resume", str(resume)]
                    if resume == saved:  # (the state before it is named where it is chosen)
                        print(f"{run['name']}: resuming from {resume} (step {resumed_from})", flush=True)
                else:  # nothing to go on from: start afresh, with what a died run left moved aside
                    set_aside(out, run["name"])
                provenance = dict(command=shlex.join(command), status="running", start=stamp(start))
                (out / "runs" / run["name"]).mkdir(parents=True, exist_ok=True)
                (out / "runs" / run["name"] / "run.json").write_text(json.dumps(provenance, indent=1))
                with open(log, "a") as f:
                    f.write(f"run.py: attempt {attempt}, {stamp(time.time())}: {shlex.join(command)}\n")
                threads = threads_per_run(args)  # no oversubscribed cores
                attempt_start = time.time()
                try:
                    result = launch(backend, args, command, out, log, threads, handles, run["name"], run_lock.fileno())
                    code, where, failure = result["returncode"], result["where"], None
                except Exception as e:  # the cluster lost the run: a failed attempt like any other
                    lines = str(e).strip().splitlines() or [""]
                    code, failure = None, f"{type(e).__name__}: {lines[-1][:300]}"
                    print(f"{run['name']}: attempt {attempt}: {failure}", flush=True)
                attempt_s.append(round(time.time() - attempt_start, 1))
                if code not in (0, None) and not stopped and failure is None:
                    failure = last_line(log)  # the run's own one line (or a traceback's last)
                if code == 0 or stopped:  # finished, or this driver was stopped: not a failure to retry
                    break
            wall_s = time.time() - start
            # the whole run's time: this call's, and that of the calls before it when this one went on from their
            # checkpoint; None when that is not known (a driver killed outright writes no record)
            run_wall_s = wall_s if went_on is None else wall_s + earlier_s if earlier_s is not None else None
            run.update(summarise(out / "runs" / run["name"]), wall_s=wall_s, returncode=code, run_wall_s=run_wall_s,
                       attempt_wall_s=attempt_s)
            status = ("finished" if code == 0 else "interrupted" if stopped and code in INTERRUPTED | {None}
                      else "failed")
            provenance = dict(command=shlex.join(command), commit=commit.removesuffix("+dirty"), dirty=commit.endswith("+dirty"),
                              **where, start=stamp(start), end=stamp(time.time()), returncode=code, status=status,
                              failure=failure, resumed_from=resumed_from, attempts=attempt)
            if (out / "runs" / run["name"]).is_dir():  # the run's own folder: run.json beside its logs
                (out / "runs" / run["name"] / "run.json").write_text(json.dumps(provenance, indent=1))
            record = dict(env_id=run["env_id"], mode=run["mode"], seed=run["seed"], **provenance,
                          **{k: run[k] for k in ("wall_s", "run_wall_s", "attempt_wall_s", "sps", "gps", "curve",
                                                 "eval_lengths", "eval_forward", "train_returns", "learning", "timing")})
            run.update(commit=provenance["commit"], dirty=provenance["dirty"], status=status)
            write_atomically(out / "records" / f"{run['name']}.json", json.dumps(record))  # a record is whole or absent
            if code == 0 and args.delete_checkpoints:  # only once the record is safe
                saved.unlink(missing_ok=True)
                Path(previous_path(saved)).unlink(missing_ok=True)
        print(f"{run['name']}: {status}, exit {code} after {run['wall_s']:.0f} s"
              + (f": {failure}" if status == "failed" and failure else ""), flush=True)
        with lock:
            report(args, out, runs, write)
        return run

    done, broken = [run for run in runs if load_record(run)], []
    lost = [run["name"] for run in runs if run not in done and (run["env_id"], run["mode"], str(run["seed"])) in old_results]
    if lost:  # a folder whose runs were deleted (before records existed): its results.csv is all that is left of them
        sys.exit(f"run.py: error: {out}/results.csv holds {len(lost)} finished runs that have neither a record nor a run "
                 f"folder now ({', '.join(lost[:5])}); --report-only would drop them, so nothing was written")
    if not args.report_only:
        todo = [run for run in runs if run not in done]
        later = todo[args.max_runs:] if args.max_runs is not None else []
        todo = todo[:args.max_runs]  # all of them without --max-runs
        commit = git_commit()
        print(f"{len(runs)} runs, {len(done)} already done, {len(todo)} to run, {args.workers} at a time, into {out}"
              + (f"; {len(later)} left for a later call (--max-runs {args.max_runs}): {', '.join(r['name'] for r in later)}"
                 if later else ""), flush=True)
        held = []  # each run's lock, free unless a process left by a killed driver still writes the run
        for run in todo:
            run_lock = hold_lock(out / "locks" / f"{run['name']}.lock", "")
            held.append(run["name"]) if run_lock is None else run_lock.close()
        if held:
            sys.exit(f"run.py: error: {len(held)} runs in {out} are still written by processes that a killed run.py left "
                     f"({', '.join(held[:5])}); `fuser {out}/locks/*.lock` names them; stop them (SIGTERM: they checkpoint) "
                     "and issue the sweep again")
        backend = start_backend(args, out) if todo else None
        previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
                futures = [pool.submit(run_one, run) for run in todo]
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        broken = [(run["name"], f.exception()) for run, f in zip(todo, futures) if f.exception() is not None]
        for name, e in broken:  # a bug of run.py's own, not the run's: named, and the others still reported
            print(f"run.py: error while handling {name}: {type(e).__name__}: {e}", flush=True)
    written = report(args, out, runs, write)
    if not args.report_only and stopped:
        sys.exit(128 + stopped[0])
    failed = [run["name"] for run in todo if run.get("status") == "failed"] if not args.report_only else []
    if failed:
        sys.exit(f"run.py: {len(failed)} of {len(todo)} runs failed ({', '.join(failed[:5])}"
                 f"{', ...' if len(failed) > 5 else ''}): each one's reason is above and in its record's `failure`")
    if broken or not written:
        sys.exit(1)


def resume_point(name: str, saved: Path) -> tuple:
    """The checkpoint a run goes on from and its step: the last good one (`saved`), or, when that is shown to be bad,
    the good state before it; (None, None) when there is neither. A checkpoint shown to be bad (unreadable, or its
    content not matching its checksum) is renamed {script}.corrupt.pt (or .prev.corrupt.pt) beside it, for a look, and
    said so; one that
    cannot be read now (an I/O error) raises OSError and is left as it is."""
    for path in (saved, Path(previous_path(saved))):
        try:
            step = verified_step(path)
        except CheckpointError as e:
            aside = path.with_name(f"{path.stem}.corrupt{path.suffix}")  # maper_sac.corrupt.pt, maper_sac.prev.corrupt.pt
            path.replace(aside)
            print(f"{name}: {e}: moved to {aside}", flush=True)
            continue
        if step is not None:
            if path != saved:
                print(f"{name}: resuming from the good state before it, {path} (step {step})", flush=True)
            return path, step
    return None, None


def set_aside(out: Path, name: str) -> None:
    """Before a run starts afresh: move what an earlier attempt left in its folder (TensorBoard events, an
    .error.pt, a corrupt checkpoint) to set-aside/{name}.{time}/ in --out, and say where; nothing is deleted."""
    folder = out / "runs" / name
    if not folder.is_dir() or not any(p.name != "run.json" for p in folder.iterdir()):
        shutil.rmtree(folder, ignore_errors=True)  # nothing but the provenance of an attempt that never started
        return
    aside = out / "set-aside" / f"{name}.{time.strftime('%Y%m%d-%H%M%S')}"
    aside.parent.mkdir(exist_ok=True)
    for n in range(2, 1000):  # two attempts within a second
        if not aside.exists():
            break
        aside = aside.with_name(f"{name}.{time.strftime('%Y%m%d-%H%M%S')}-{n}")
    folder.replace(aside)
    print(f"{name}: no checkpoint to go on from: starting afresh; what the earlier attempt left is in {aside}", flush=True)


def stamp(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t))


def write_atomically(path: Path, content: str | bytes) -> None:
    """Write `content` to `path` through a temporary file, synced to disk before it is renamed over `path`: a full
    disk or a crash leaves `path` as it was (the temporary file removed), never half-written."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb" if isinstance(content, bytes) else "w") as f:
            f.write(content)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)
    directory = os.open(path.parent, os.O_RDONLY)  # and the rename itself
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


class Writable:
    """Whether a folder can be written (truthy), and if not, why (`reason`)."""

    def __init__(self, reason: str = None):
        self.reason = reason

    def __bool__(self):
        return self.reason is None


def can_write(folder: Path) -> Writable:
    """Whether `folder` (made if missing) takes a file: tried with a small one, removed at once."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return Writable()
    except OSError as e:
        return Writable(e.strerror or type(e).__name__)


def last_line(log: Path) -> str | None:
    """The last non-empty line of a run's log (the scripts end a failed run with one line saying why), or None."""
    try:
        with open(log, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            lines = [line.strip() for line in f.read().decode(errors="replace").splitlines() if line.strip()]
    except OSError:
        return None
    return lines[-1][:300] if lines else None


def finished(run: dict) -> bool:
    """Whether a run's record says it ran to its end (records from before `status` existed: exit code 0)."""
    return run.get("returncode") == 0 and run.get("status", "finished") == "finished"


def report(args, out: Path, runs: list, write: bool = True):
    """results.csv, results.md and curves.png of the command's runs: the results of the finished ones (a run's
    record says so), and which runs have not finished; only printed when `write` is False. Each file is written
    whole or not at all; returns False, having said so in one line, when one could not be written."""
    asked = runs
    runs = [run for run in runs if "returncode" in run]  # recorded: finished, interrupted or failed
    for run in runs:
        run.setdefault("status", "finished" if run["returncode"] == 0 else "failed")
        # an interrupted or failed run's last evaluation is not a final return
        run["final_eval"] = run["curve"][-1][1] if finished(run) and run["curve"] else None
        reached = [step for step, value in run["curve"] if args.threshold is not None and value >= args.threshold]
        run["steps_to_threshold"] = reached[0] if reached and finished(run) else None

    columns = ["env_id", "mode", "seed", "status", "final_eval", "steps_to_threshold", "sps", "gps", "wall_s",
               "returncode", "commit", "dirty"]
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=columns, extrasaction="ignore")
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
    done = [run for run in runs if finished(run)]

    def speeds(env_id, mode, key):
        return [r[key] for r in done if r["env_id"] == env_id and r["mode"] == mode and r[key]]

    for env_id in args.env_ids:
        for mode in args.modes:  # seeds: finished / asked for
            group = [r for r in done if r["env_id"] == env_id and r["mode"] == mode]
            row = f"| {env_id} | {mode} | {len(group)}/{sum(r['env_id'] == env_id and r['mode'] == mode for r in asked)} | "
            row += f"{mean_std([r['final_eval'] for r in group])} |"
            if threshold:  # runs that never reached it are left out of the mean and counted
                reached = [r["steps_to_threshold"] for r in group if r["steps_to_threshold"] is not None]
                row += f" {mean_std(reached)} ({len(reached)}/{len(group)} reached) |"
            row += f" {mean_std(speeds(env_id, mode, 'sps'))} | {mean_std(speeds(env_id, mode, 'gps'))} |"
            for key in ("sps", "gps") if args.ratio_to else ():  # time ratio = inverse speed ratio
                base, mine = speeds(env_id, args.ratio_to, key), speeds(env_id, mode, key)
                row += f" {np.mean(base) / np.mean(mine):.3f} |" if base and mine else " n/a |"
            lines.append(row)
    unfinished = [f"{r['name']} ({r['status'] if 'returncode' in r else 'no record: running, killed or not started'})"
                  for r in asked if not finished(r)]
    if unfinished:
        lines += ["", f"Not finished, not in the table ({len(unfinished)}): {', '.join(unfinished)}."]
    names = {r["name"] for r in asked}
    others = [p.stem.split("__")[1] for p in sorted((out / "records").glob("*.json")) if p.stem not in names
              and p.stem.count("__") == 2]
    if others:  # records of this folder that another command made (other modes or seeds)
        counted = ", ".join(f"{m} ({others.count(m)})" for m in sorted(set(others)))
        lines += ["", f"This report covers the runs of the command above only; the folder has other records too: "
                      f"{counted} (by mode; `--report-only` with their modes and seeds reports them)."]
    print("\n".join(lines))
    if not write:
        return True
    try:
        write_atomically(out / "results.csv", table.getvalue())
        write_atomically(out / "results.md", "\n".join(lines) + "\n")
        figure = curves_png(args, done)
        if figure is not None:
            write_atomically(out / "curves.png", figure)
    except OSError as e:
        print(f"run.py: error: the report could not be written into {out} ({e.strerror or e}); the files there are "
              "as they were, and the records are kept: `--report-only` writes it again", flush=True)
        return False
    return True


def curves_png(args, done: list) -> bytes | None:
    """curves.png's bytes: each env's eval/episodic_return, mean over seeds with its 95% interval, per mode."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    if not any(r["curve"] for r in done):
        return None
    fig, axes = plt.subplots(1, len(args.env_ids), figsize=(5 * len(args.env_ids), 3.6), squeeze=False)
    for ax, env_id in zip(axes[0], args.env_ids):
        for mode in args.modes:
            curves = [r["curve"] for r in done if r["env_id"] == env_id and r["mode"] == mode and r["curve"]]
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
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    return png.getvalue()


if __name__ == "__main__":
    main()
