"""Checkpoints that resume a run: everything a training loop needs to go on, in one file.

A checkpoint is a dict of tensors and plain Python values (no pickled objects), written to a temporary
file, flushed to disk and then renamed over the old one, so a crash while writing leaves the previous
checkpoint whole; it loads with `torch.load(path, weights_only=True)`. Each script decides what goes in;
this module holds the parts they share: random states, the atomic write, the checks made before a
resume, the fresh episode a resume starts, and the stop signals.

Three files per run folder: `{script}.pt`, the last good state (periodic, final, or on a stop signal, each at
the end of a whole iteration), which `--resume` and benchmarks/run.py's retries go on from;
`{script}.prev.pt`, the good state before it (each save moves the last one there), which run.py falls back
to when the last one is corrupt; and `{script}.error.pt`, the state at an error (possibly half-updated: NaN
weights, the failing step's transition in the buffer), kept apart for inspection so that it never replaces
the good ones.

Every checkpoint carries a SHA-256 checksum of its content (each tensor's dtype, shape and bytes, and every
plain value), computed when it is written and verified when it is loaded (`load`, `verified_step`): a file
damaged on disk or in a copy is refused with one line naming it instead of being resumed from.
"""

import dataclasses
import errno
import hashlib
import math
import os
import random
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch

from common.buffer import Diverged  # the algorithm's parts import nothing of this file

FORMAT = 1  # bump when the layout changes; older checkpoints are then refused
RUN_CONTROL = {  # flags that may differ between a run and its resume: they do not change the algorithm.
    # total_timesteps shortens or extends a run; β's schedule, which depends on it, stays on the horizon of the
    # run that made the checkpoint (`beta_horizon`)
    "total_timesteps", "epochs", "eval_frequency", "eval_episodes", "eval_max_steps", "checkpoint_frequency",
    "save_buffer", "save_model", "resume", "track", "wandb_project_name", "wandb_entity", "capture_video", "cuda",
    "run_name",
}


class CheckpointError(Exception):
    """A checkpoint that cannot be resumed here; the message says why."""


class SaveFailed(Exception):
    """A checkpoint could not be written (a full disk, a folder that cannot be written): the checkpoints written
    before it are intact and its temporary file is removed; the message says why and what is left."""


def _why_not_written(error: BaseException, folder: Path) -> str:
    """Why a write into `folder` failed, in words: a full disk named as such (torch reports one as a RuntimeError
    of its zip writer, "unexpected pos ...", the OSError behind it lost), else the error's own first line."""
    chain, seen = [], error
    while seen is not None and len(chain) < 8:
        chain.append(seen)
        seen = seen.__cause__ or seen.__context__
    codes = {e.errno for e in chain if isinstance(e, OSError)}
    try:
        full = shutil.disk_usage(folder).free < 1 << 20
    except OSError:
        full = False
    if errno.ENOSPC in codes or errno.EDQUOT in codes or full:
        return "the disk is full"
    first = next((e for e in chain if isinstance(e, OSError) and e.strerror), error)
    text = first.strerror if isinstance(first, OSError) and first.strerror else str(first).strip().splitlines()[0][:200]
    return f"{type(first).__name__}: {text}"


def _state(g):
    return g.get_state() if isinstance(g, torch.Generator) else g.bit_generator.state


def _set_state(g, state) -> None:
    if isinstance(g, torch.Generator):
        g.set_state(state)
    else:
        g.bit_generator.state = state


def rng_states(device: torch.device | str = "cpu", **generators: np.random.Generator | torch.Generator) -> dict:
    """The global random states (Python, numpy, torch on CPU, and on the run's own GPU when `device` is one) and those
    of the named generators (numpy or torch)."""
    legacy = np.random.get_state(legacy=False)
    state = dict(python=random.getstate(), torch=torch.get_rng_state(),
                 numpy=dict(legacy, state=dict(key=torch.from_numpy(legacy["state"]["key"].astype(np.int64)),
                                               pos=int(legacy["state"]["pos"]))),
                 generators={name: _state(g) for name, g in generators.items()})
    if torch.device(device).type == "cuda":  # the run's device only: a resume may see fewer GPUs, or none
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


_SAID = set()  # the reseeding lines already printed (a resume restores the states twice)


def _set_or_reseed(name: str, g, state) -> None:
    """Restore a generator's saved state; a torch generator whose state was made on another kind of device (a CUDA
    generator's 16 bytes against a CPU generator's 5,056, or back: the run moved between --cuda and --no-cuda) cannot
    take it, and is seeded from that state instead, with one line saying so."""
    if isinstance(g, torch.Generator) and g.get_state().numel() != state.numel():
        seed = int.from_bytes(hashlib.sha256(state.numpy().tobytes()).digest()[:8], "little")
        g.manual_seed(seed)
        if name not in _SAID:
            _SAID.add(name)
            print(f"checkpoint: the random state of {name} was saved on another kind of device ({g.device.type} "
                  f"here): reseeded from it, so this resume is not the run an uninterrupted one would be",
                  file=sys.stderr, flush=True)
        return
    _set_state(g, state)


def set_rng_states(state: dict, **generators: np.random.Generator | torch.Generator) -> None:
    """Restore what `rng_states` saved, into the global generators and the named ones."""
    missing = sorted(set(generators) - set(state["generators"]))
    if missing:
        raise CheckpointError(f"the checkpoint holds no random state for {', '.join(missing)} (it was made by an "
                              "older version of this script)")
    random.setstate((state["python"][0], tuple(state["python"][1]), state["python"][2]))
    torch.set_rng_state(state["torch"])
    legacy = state["numpy"]
    np.random.set_state(dict(legacy, state=dict(key=legacy["state"]["key"].numpy().astype(np.uint32),
                                                pos=legacy["state"]["pos"])))
    if isinstance(state.get("cuda"), torch.Tensor) and torch.cuda.is_available():  # the run's GPU, if it has one now
        torch.cuda.set_rng_state(state["cuda"])  # (a list: every GPU's, from older checkpoints; not restored)
    for name, g in generators.items():
        _set_or_reseed(name, g, state["generators"][name])


def _digest(value, h) -> None:
    """Feed `value` (a checkpoint's dict of tensors and plain values) into the hash `h`, in an order and an encoding
    that a save and a load give alike: dict items by key, lists and tuples alike (a load may turn one into the
    other), each tensor as its dtype, shape and the bytes of its values."""
    if isinstance(value, dict):
        h.update(b"{%d" % len(value))
        for key in sorted(value, key=repr):
            h.update(repr(key).encode())
            _digest(value[key], h)
    elif isinstance(value, (list, tuple)):
        h.update(b"[%d" % len(value))
        for item in value:
            _digest(item, h)
    elif isinstance(value, torch.Tensor):
        t = value.detach().cpu()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        flat = t.reshape(-1)  # a view where it can be (the buffer's gigabytes are not copied to be hashed)
        if flat.stride(0) != 1:  # e.g. an expanded or an empty tensor: its values laid out once
            flat = torch.empty(flat.numel(), dtype=flat.dtype).copy_(flat)
        h.update(memoryview(flat.view(torch.uint8).numpy()))
    else:  # int, float, bool, str, None: repr is exact (a float's repr round-trips)
        h.update(f"{type(value).__name__}:{value!r}".encode())


def checksum(state: dict) -> str:
    """SHA-256 of a checkpoint's content, its own "checksum" entry left out."""
    h = hashlib.sha256()
    _digest({k: v for k, v in state.items() if k != "checksum"}, h)
    return h.hexdigest()


def check_finite(values: dict, step: int) -> None:
    """Raise Diverged naming those of `values` ({name: float}, e.g. an update window's logged means, read from the
    device anyway) that are NaN or infinite."""
    bad = [name for name, value in values.items() if not math.isfinite(value)]
    if bad:
        raise Diverged(f"{', '.join(bad[:4])} became NaN or infinite by step {step}: the network has diverged; try a "
                       "lower --learning-rate")


def check_finite_parameters(modules: dict, step: int) -> None:
    """Before a good checkpoint is written: raise Diverged naming the networks among `modules` (optimizers are
    skipped) with a NaN or infinite parameter, so that a diverged state is never saved as a good one. One read-back
    from the device per checkpoint."""
    nets = {name: m for name, m in modules.items() if isinstance(m, torch.nn.Module)}
    finite = torch.stack([torch.stack([p.isfinite().all() for p in m.parameters()]).all() for m in nets.values()])
    bad = [name for name, ok in zip(nets, finite.tolist()) if not ok]
    if bad:
        raise Diverged(f"the parameters of {', '.join(bad[:4])} became NaN or infinite by step {step}: the network "
                       "has diverged; try a lower --learning-rate")


def error_path(path) -> str:
    """Where the state at an error goes, beside the checkpoint `path` and never over it: {script}.error.pt."""
    path = Path(path)
    return str(path.with_name(path.stem + ".error" + path.suffix))


def _on_cpu(value):
    """`value` (a checkpoint's dict) with every tensor on the CPU (a CPU tensor as it is, not copied)."""
    if isinstance(value, dict):
        return {k: _on_cpu(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_on_cpu(v) for v in value) if not hasattr(value, "_fields") else value
    return value.detach().cpu() if isinstance(value, torch.Tensor) else value


def previous_path(path) -> str:
    """Where the good state before the last one is kept, beside the checkpoint `path`: {script}.prev.pt."""
    path = Path(path)
    return str(path.with_name(path.stem + ".prev" + path.suffix))


def save(state: dict, path) -> None:
    """Write `state` and its checksum to `path` atomically: to path.tmp first, synced to disk, then renamed over
    path (and the rename synced), so that a crash or power loss leaves either the old checkpoint or the new one.
    A good checkpoint (not an .error.pt) that `path` held of another step is moved to previous_path(path) first.
    A write that fails (a full disk) removes its temporary file and raises SaveFailed; nothing else is touched.
    The state at an error ({script}.error.pt) is marked so (`at_error`): `load` never resumes from it."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    state = _on_cpu(dict(state, format=FORMAT))  # readable on a machine with no GPU
    if path.stem.endswith(".error"):
        state["at_error"] = True
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            torch.save(dict(state, checksum=checksum(state)), f)
            f.flush()
            os.fsync(f.fileno())
    except (OSError, RuntimeError) as e:
        tmp.unlink(missing_ok=True)
        raise SaveFailed(f"could not write the checkpoint {path}: {_why_not_written(e, path.parent)}") from None
    if not path.stem.endswith(".error") and path.exists() and saved_step(path) != state.get("global_step"):
        os.replace(path, previous_path(path))  # (a save at the step of the last one, e.g. the final one, replaces it)
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def saved_step(path):
    """The `global_step` of the checkpoint at `path`, read without loading its tensors (memory-mapped) and
    without verifying them, or None when there is no readable checkpoint there."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=True).get("global_step")
    except Exception:
        return None


def _read(path, mmap: bool = False) -> dict:
    """The checkpoint at `path`, its checksum verified. Raises FileNotFoundError when there is none, OSError when it
    cannot be read now (an I/O error: it may be good), and CheckpointError when it is shown to be bad (not a
    readable torch file, not a checkpoint of these scripts, or a content that does not match its checksum)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except OSError:
        raise
    except Exception:  # torch's own text (cut mid-sentence, or advice to load unsafely) is not passed on
        raise CheckpointError(f"cannot read checkpoint {path}: the file is damaged (empty, truncated or overwritten) "
                              f"or not a checkpoint of these scripts{_before_it(path)}") from None
    if not isinstance(state, dict) or "script" not in state or "args" not in state or "global_step" not in state:
        raise CheckpointError(f"{path} is not a checkpoint of these scripts{_before_it(path)}")
    if "checksum" in state and checksum(state) != state["checksum"]:
        raise CheckpointError(f"{path} is corrupt: its content does not match the checksum written with it"
                              f"{_before_it(path)}")
    return state


def _before_it(path) -> str:
    """"; the good state before it is in {script}.prev.pt" where that file exists beside `path`, else ""."""
    previous = previous_path(path)
    return f"; the good state before it is in {previous}" if not Path(path).stem.endswith(".prev") \
        and os.path.exists(previous) else ""


def verified_step(path):
    """The `global_step` of the checkpoint at `path` once its checksum is verified (memory-mapped: its tensors are
    read page by page, never held in memory at once), or None when there is no file there. Raises CheckpointError
    when the checkpoint is shown to be bad, OSError when it cannot be read now."""
    try:
        return _read(path, mmap=True)["global_step"]
    except FileNotFoundError:
        return None


def reset_as_saved(reset, state: dict, generators) -> tuple:
    """Start a resumed run's fresh episode reproducibly: restore the saved random states, call `reset()` (its
    start state and any noise then come from the restored generators, not from OS entropy), and restore the
    states again, so the run goes on from exactly the saved random states. `generators` is a function that
    returns the named generators (an env's or a space's generator is replaced when it is seeded)."""
    set_rng_states(state, **generators())
    result = reset()
    set_rng_states(state, **generators())
    return result


def load(path, script: str, args: dict) -> dict:
    """Read a checkpoint of `script` and check that it resumes the run `args` describes: the same
    script, format and algorithm arguments (all but RUN_CONTROL). Raises CheckpointError."""
    try:
        state = _read(path)
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path} ({type(e).__name__}: {str(e)[:200]})") from None
    if state.get("at_error") or Path(path).stem.endswith(".error"):
        good = Path(path).with_name(Path(path).name.replace(".error", ""))
        good = good if good.exists() else Path(previous_path(good))
        last = f"the last good one is {good}" if good.exists() else "there is no good checkpoint beside it"
        raise CheckpointError(f"{path} is the state at an error (possibly NaN weights), kept for inspection and never "
                              f"resumed from; {last}")
    if state["script"] != script:
        raise CheckpointError(f"{path} is a checkpoint of {state['script']}, not of {script}")
    if state.get("format") != FORMAT:
        raise CheckpointError(f"{path} has checkpoint format {state.get('format')}; this {script} reads format "
                              f"{FORMAT}")
    saved = state["args"]
    newer = sorted(k for k in set(args) - set(saved) if k not in RUN_CONTROL)
    if newer:  # its run may have done what the flag's default does now, or not: refused rather than guessed
        listed = ", ".join(f"--{k.replace('_', '-')}" for k in newer[:6])
        raise CheckpointError(f"{path} was made by an older {script}, before {listed} existed; resume it with the "
                              "code that made it")
    differ = sorted(k for k in set(args) | set(saved) if k not in RUN_CONTROL and args.get(k) != saved.get(k))
    if differ:
        listed = ", ".join(f"--{k.replace('_', '-')} {saved.get(k)!r} (now {args.get(k)!r})" for k in differ[:6])
        raise CheckpointError(f"{path} is from another run: it was made with {listed}; resume with the same flags")
    return state


def to_device(tensor, device):
    """tensor.to(device), passing None through (a state that has not begun, e.g. an update window's sums)."""
    return None if tensor is None else tensor.to(device)


def load_into(module_or_optimizer, state_dict, what: str) -> None:
    """load_state_dict, with a CheckpointError naming `what` when shapes or keys do not match."""
    try:
        module_or_optimizer.load_state_dict(state_dict)
    except (RuntimeError, ValueError, KeyError) as e:
        first_line = str(e).splitlines()[0][:200]
        raise CheckpointError(f"the checkpoint's {what} does not fit this run ({first_line})") from None


class StopSignals:
    """While active, SIGTERM, SIGINT, SIGHUP and SIGUSR2 (a pre-emption, Ctrl-C, a closed terminal, a cluster's
    warning that the job's time is up: Slurm's --signal, submitit's default) only set `received` to the signal's
    name: the training loop finishes its iteration, checkpoints and exits with 128 + the signal's number. A
    second Ctrl-C (SIGINT) stops at once; any other repeated signal changes nothing (a cluster may send two, or
    send one to the job and to each of its processes, and a sweep driver forwards what it gets; the cluster
    kills with SIGKILL when its grace period ends)."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGUSR2)

    def __init__(self):
        self.received = None
        self._previous = {}

    def _handle(self, signum, frame):
        if self.received is not None:
            if signum == signal.SIGINT:  # Ctrl-C twice: stop now
                print("second Ctrl-C: stopping at once, without a checkpoint", file=sys.stderr, flush=True)
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)
            return
        self.received = signal.Signals(signum).name

    def __enter__(self):
        for s in self.SIGNALS:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False

    @property
    def exit_code(self) -> int:
        return 128 + signal.Signals[self.received].value


def save_at_error(save, script: str) -> bool:
    """Call `save()`, which writes the state at an error to its own file, and say whether it did: when that fails too
    (after a sticky CUDA error, say), one line says so and the first error is still the one the run ends with."""
    try:
        save()
        return True
    except Exception as failed:
        print(f"{script}: the state at the error could not be saved ({type(failed).__name__}: {str(failed)[:200]})",
              file=sys.stderr)
        return False


def where_stopped(script: str, step: int, path, error_saved: bool = True) -> str:
    """The line a run that stopped on an error prints: the step, and (with checkpoints on, `path` given) which
    file holds the state at the error (unless it could not be saved) and which the last good state."""
    where = f"{script}: stopped at step {step}"
    if path is None:
        return where
    good = f"the last good checkpoint in {path}" if os.path.exists(path) else "no good checkpoint before it"
    at_error = f"the state at the error in {error_path(path)}" if error_saved else "the state at the error not saved"
    return f"{where}; {at_error}, {good}"


# ---- a run's lifecycle: what every script does around its training loop, so that the loop holds only the algorithm


def resolve_run(args, script: str) -> tuple:
    """The run `args` asks for, before anything runs: (the checkpoint to resume from, or None; the run name; the
    checkpoint's path, runs/{run}/{exp_name}.pt; whether this run writes checkpoints). A --resume that is not this
    run's (another script, other algorithm flags, another --run-name) stops here with one line and exit code 1. A run
    that starts says so on stderr in one line (what runs, and where it writes), then, resumed, from where."""
    resumed = None
    if args.resume:
        try:
            resumed = load(args.resume, script, dataclasses.asdict(args))
        except CheckpointError as e:
            raise SystemExit(f"{script}: error: {e}") from None
        if args.run_name not in (None, resumed["run_name"]):
            raise SystemExit(f"{script}: error: --resume {args.resume} continues run {resumed['run_name']!r}, "
                             f"not --run-name {args.run_name!r}")
    run_name = resumed["run_name"] if resumed else (
        args.run_name or f"{args.env_id.replace('/', '_')}__{args.exp_name}__{args.seed}__{int(time.time())}")
    unwritable = cannot_write(Path("runs") / run_name)
    if unwritable:
        raise SystemExit(f"{script}: error: cannot write the run's folder {Path('runs', run_name).absolute()} "
                         f"({unwritable}); start the run from a folder that can be written")
    # a redirected run's first line
    print(f"{script}: {args.env_id}, --replay {args.replay} --model-heads {args.model_heads}, seed {args.seed}, "
          f"{args.total_timesteps:,} steps; logs in runs/{run_name}", file=sys.stderr, flush=True)
    if resumed:
        print(f"{script}: resuming run {run_name} from {args.resume} at step {resumed['global_step']}",
              file=sys.stderr, flush=True)
    return resumed, run_name, f"runs/{run_name}/{args.exp_name}.pt", args.save_model or args.checkpoint_frequency > 0


def cannot_write(folder: Path) -> str | None:
    """Why `folder` could not be made and written (e.g. "Read-only file system"), or None: a small file is written in
    its nearest existing parent and removed, and nothing is left behind."""
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is not a folder"
    probe = existing / f".write-test.{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        return e.strerror or type(e).__name__
    return None


class RunParts:
    """A run's checkpoint wiring in one place: what every checkpoint of the script holds besides its loop's own state.

    `modules`: the networks and optimizers by name; `loss_weights`: the DynamicLossWeights; `buffers()`: the replay
    buffers by name, each (buffer, what to call it in a message), looked up when used (MBPO replaces its model pool as
    the horizon grows); `generators()`: the random generators by name, looked up when used too (seeding an env or a
    space replaces its generator). With `save_buffers` the buffers' contents are saved, else None under their names.
    `save(path, global_step, **loop_state)` writes a checkpoint (docs/usage.md: Checkpoints); `restore(resumed)`
    loads one into the parts."""

    def __init__(self, script: str, args, run_name: str, device, *, path: str, modules: dict, loss_weights, buffers,
                 generators, save_buffers: bool):
        self.script, self.args, self.run_name, self.device, self.path = script, args, run_name, device, path
        self.modules, self.loss_weights, self.buffers, self.generators = modules, loss_weights, buffers, generators
        self.save_buffers = save_buffers

    def save(self, path: str, global_step: int, **loop_state) -> None:
        if path == self.path:  # never a diverged state as the good one
            check_finite_parameters(self.modules, global_step)
        state = {name: module.state_dict() for name, module in self.modules.items()}
        buffers = {name: buffer.state_dict() if self.save_buffers else None
                   for name, (buffer, _) in self.buffers().items()}
        save(dict(state, script=self.script, args=dataclasses.asdict(self.args), run_name=self.run_name,
                  global_step=global_step, loss_weights=self.loss_weights.state_dict(),
                  rng=rng_states(self.device, **self.generators()), **buffers, **loop_state), path)

    def restore(self, resumed: dict) -> tuple:
        """Load the checkpoint `resumed` (read by resolve_run) into the networks, optimizers, loss weights and
        buffers (one saved without --save-buffer is left empty). Hands back its xi and its update window's sums, on
        the device; the script restores its own counters and random states. A checkpoint that does not fit stops
        here with one line."""
        try:
            for name, module in self.modules.items():
                load_into(module, resumed[name], name)
            self.loss_weights.load_state_dict(resumed["loss_weights"], self.device)
            for name, (buffer, what) in self.buffers().items():
                if resumed[name] is not None:
                    load_into(buffer, resumed[name], what)
        except CheckpointError as e:
            raise SystemExit(f"{self.script}: error: --resume {self.args.resume}: {e}") from None
        return resumed["xi"].to(self.device), to_device(resumed["window_stats"], self.device)


class Lifecycle:
    """The `with` around a training loop: everything but the algorithm.

    While inside: a stop signal (StopSignals) only sets `stop`; the loop ends its iteration and breaks. At the end
    of each iteration the loop calls `save_if_due(iteration)`: a checkpoint every `frequency` env steps (one
    iteration is `steps_per_iteration` env steps), and the iteration noted as the last one finished. On leaving:
      - normally: the final checkpoint (when `checkpointing`);
      - after a stop signal: the checkpoint (when `checkpointing`), then exit with 128 + the signal's number;
      - on an error: the state at the error in {script}.error.pt (the last good checkpoint is kept, for --resume
        and run.py's retries), and one line saying where the run stopped; a diverged run (Diverged) ends with that
        line and exit code 1, no traceback; any other error is raised on;
    and in every case the callables in `close` (the log writer, the envs) are called.
    `save(iteration, path)` is the script's own: it writes everything its loop needs to go on after `iteration`."""

    def __init__(self, script: str, save, path: str, checkpointing: bool, frequency: int, start: int, end: int,
                 steps_per_iteration: int = 1, close=()):
        self.script, self._save, self.path, self.checkpointing = script, save, path, checkpointing
        self.frequency, self.done, self.end, self.steps = frequency, start, end, steps_per_iteration
        self._close, self._signals, self._saving = close, StopSignals(), False

    @property
    def stop(self):
        """The name of the stop signal received (SIGTERM, ...), or None."""
        return self._signals.received

    def save_if_due(self, iteration: int) -> None:
        """Iteration `iteration` is finished: its checkpoint, when one is due."""
        self.done = iteration
        if self.frequency and iteration * self.steps % self.frequency < self.steps:
            self._saving = True  # an error from here on is the save's: the iteration itself was done
            self._save(iteration, self.path)
            self._saving = False

    def __enter__(self):
        self._signals.__enter__()
        return self

    def _finish(self) -> None:
        if self.checkpointing:
            self._saving = True
            self._save(self.done, self.path)
            self._saving = False
            if self.stop is None:
                print(f"checkpoint saved to {self.path}", file=sys.stderr)
        if self.stop is not None:
            raise SystemExit(self._signals.exit_code)

    def __exit__(self, kind, error, traceback):
        try:
            in_final_save = False
            if error is None:
                try:
                    self._finish()
                except (Exception, KeyboardInterrupt) as e:  # the final save itself failed (a diverged network)
                    error, in_final_save = e, True
            if not isinstance(error, (Exception, KeyboardInterrupt)):  # None, or SystemExit: nothing to add
                return False
            if isinstance(error, SaveFailed):  # the disk, not the run: nothing more is written, one line
                good = saved_step(self.path)
                last = (f"the last good checkpoint is {self.path} (step {good})" if good is not None
                        else "no good checkpoint was written before it")
                raise SystemExit(f"{self.script}: stopped at step {self.done * self.steps}: {error}; {last}") from None
            error_saved = self.checkpointing and save_at_error(
                lambda: self._save(self.done, error_path(self.path)), self.script)
            step = (self.done + (self.done < self.end and not self._saving)) * self.steps  # the step it was on
            where = where_stopped(self.script, step, self.path if self.checkpointing else None, error_saved)
            if isinstance(error, Diverged):  # the run has diverged: one line, no traceback
                raise SystemExit(f"{where}: {error}") from None
            print(f"{where}: {type(error).__name__}: {error}", file=sys.stderr)
            if in_final_save:
                raise error
            return False  # the loop's error goes on up
        finally:
            for close in self._close:
                close()
            self._signals.__exit__(None, None, None)
            if self.stop is not None:
                print(f"{self.script}: stopped by {self.stop} at step {self.done * self.steps}"
                      + (f"; resume with --resume {self.path}" if self.checkpointing else " (no checkpoint: "
                         "--checkpoint-frequency N or --save-model write one)"), file=sys.stderr)
