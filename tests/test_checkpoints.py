"""Checkpoints and resumes: a resumed run goes on exactly, bad checkpoints are refused before anything
runs, and a run stopped by SIGTERM leaves a checkpoint it can resume from."""

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv

import common
import common.checkpoint
from conftest import ROOT
from helpers import SMOKE, run_in_process, run_script, scalars
from test_mbpo import SMOKE as MBPO_SMOKE

SCRIPTS = ["maper_sac.py", "maper_td3.py"]


class FixedStartPendulum(PendulumEnv):
    """Pendulum that always starts hanging still at the bottom: its episodes do not depend on a random
    start, so a resumed run (which starts a fresh episode) sees exactly what the uninterrupted one saw."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.array([np.pi, 0.0])
        return self._get_obs(), {}


if "tests/FixedStartPendulum-v0" not in gym.registry:
    gym.register("tests/FixedStartPendulum-v0", entry_point=FixedStartPendulum, max_episode_steps=200)

# SMOKE on the fixed-start pendulum, loss windows of 15 steps (so one spans two bursts of 20), buffer saved
FLAGS = [*SMOKE, "--env-id", "tests/FixedStartPendulum-v0", "--loss-window", "15", "--save-buffer", "--run-name", "r"]
COMPARED = ("losses/qf_loss", "losses/actor_loss", "losses/td_error", "charts/xi_q", "charts/xi_r", "charts/beta",
            "charts/episodic_return")


def keep_checkpoints(monkeypatch, folder):
    """Make common.checkpoint.save also keep a copy of every checkpoint, named by its iteration."""
    save = common.checkpoint.save

    def save_and_keep(state, path):
        save(state, path)
        shutil.copy(path, folder / f"at{state['global_step']}.pt")

    monkeypatch.setattr(common.checkpoint, "save", save_and_keep)


def flatten(x, prefix=""):
    """A checkpoint as {path: leaf}, for an exact comparison."""
    if isinstance(x, dict):
        return {k: v for key, value in x.items() for k, v in flatten(value, f"{prefix}/{key}").items()}
    if isinstance(x, (list, tuple)):
        return {k: v for i, value in enumerate(x) for k, v in flatten(value, f"{prefix}/{i}").items()}
    return {prefix: x}


def assert_same_state(a: dict, b: dict, skip=()):
    """The same content, entry by entry, but for the entries named in `skip` (and the checksum, then, which covers
    them: where nothing is skipped, equal entries give equal checksums)."""
    fa, fb = flatten(a), flatten(b)
    assert fa.keys() == fb.keys()
    for key in fa:
        if any(s in key for s in skip) or (skip and key == "/checksum"):
            continue
        if isinstance(fa[key], torch.Tensor):
            torch.testing.assert_close(fa[key], fb[key], rtol=0, atol=0, equal_nan=True, msg=key)
        else:
            assert fa[key] == fb[key], key


@pytest.mark.parametrize("script", SCRIPTS)
@pytest.mark.parametrize("replay", ["maper", "lfiw"])  # lfiw: its ratio network and fast buffer resume too
def test_a_resumed_run_logs_what_the_uninterrupted_run_logged(tmp_path, monkeypatch, script, replay):
    # the whole run, keeping its checkpoint at step 400 (an episode boundary: 200-step episodes)
    flags = [*FLAGS, "--replay", replay, "--lfiw-fast-size", "300"]
    (tmp_path / "a").mkdir()
    keep_checkpoints(monkeypatch, tmp_path)
    run_in_process(script, tmp_path / "a", *flags, "--checkpoint-frequency", "400")
    monkeypatch.undo()
    # the same run resumed from step 400, elsewhere
    (tmp_path / "b").mkdir()
    run_in_process(script, tmp_path / "b", *flags, "--checkpoint-frequency", "400", "--resume", str(tmp_path / "at400.pt"))
    whole, resumed = scalars(tmp_path / "a" / "runs" / "r"), scalars(tmp_path / "b" / "runs" / "r")
    for key in COMPARED + ("losses/lfiw_loss",) * (replay == "lfiw"):
        after = whole[key][-len(resumed[key]):]  # what the whole run logged after step 400
        assert len(resumed[key]) > 0 and resumed[key] == after, key
    assert len(resumed["losses/qf_loss"]) == 5  # 100 gradient steps after step 400: windows 27..31 end there
    final_whole = torch.load(tmp_path / "a" / "runs" / "r" / f"{script[:-3]}.pt", weights_only=True)
    final_resumed = torch.load(tmp_path / "b" / "runs" / "r" / f"{script[:-3]}.pt", weights_only=True)
    assert_same_state(final_whole, final_resumed, skip=("train_seconds", "/resume"))


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_resume_with_another_budget_keeps_the_importance_weight_schedule(tmp_path, monkeypatch, script):
    # β rises from 0.4 to 1 over the 600 steps the run was started with, also after a resume that ends it at 500
    (tmp_path / "a").mkdir()
    keep_checkpoints(monkeypatch, tmp_path)
    run_in_process(script, tmp_path / "a", *FLAGS, "--checkpoint-frequency", "400")
    monkeypatch.undo()
    (tmp_path / "b").mkdir()
    run_in_process(script, tmp_path / "b", *FLAGS, "--total-timesteps", "500", "--save-model", "--resume", str(tmp_path / "at400.pt"))
    whole = scalars(tmp_path / "a" / "runs" / "r", with_steps=True)["charts/beta"]
    resumed = scalars(tmp_path / "b" / "runs" / "r", with_steps=True)["charts/beta"]
    assert resumed and resumed == [(step, beta) for step, beta in whole if 400 < step <= 500]
    assert resumed[-1] == (500, pytest.approx(0.4 + 0.6 * 500 / 600))  # not 1.0, as on a 500-step horizon
    assert torch.load(tmp_path / "b" / "runs" / "r" / f"{script[:-3]}.pt", weights_only=True)["beta_horizon"] == 600


@pytest.mark.parametrize("script", SCRIPTS)
def test_resuming_restores_the_saved_state_exactly(tmp_path, monkeypatch, script):
    (tmp_path / "a").mkdir()
    keep_checkpoints(monkeypatch, tmp_path)
    run_in_process(script, tmp_path / "a", *FLAGS, "--total-timesteps", "450", "--checkpoint-frequency", "450")
    saved = torch.load(tmp_path / "at450.pt", weights_only=True)
    assert saved["buffer"]["size"] == 450 and saved["iteration"] == 450
    # resumed at its end: nothing runs but the final evaluation (which changes nothing), then it saves again
    run_in_process(script, tmp_path / "a", *FLAGS, "--total-timesteps", "450", "--save-model", "--resume",
                   str(tmp_path / "at450.pt"))
    again = torch.load(tmp_path / "at450.pt", weights_only=True)
    assert_same_state(saved, again, skip=("/args/", "last_eval_step"))  # args: the run-control flags differ
    assert again["last_eval_step"] == 450  # the final evaluation ran


# per script: a short run's flags, its first network, and another env it would accept
SHORT = {"maper_sac.py": ([*SMOKE, "--total-timesteps", "300", "--eval-episodes", "0"], "actor", "MountainCarContinuous-v0"),
         "maper_td3.py": ([*SMOKE, "--total-timesteps", "300", "--eval-episodes", "0"], "actor", "MountainCarContinuous-v0"),
         "maper_rainbow.py": (["--env-id", "ALE/Pong-v5", "--total-timesteps", "110", "--learning-starts", "100",
                               "--n-step", "3", "--buffer-size", "200", "--batch-size", "8", "--hidden-size", "32",
                               "--eval-episodes", "0", "--no-cuda"], "q_network", "ALE/Breakout-v5"),
         "maper_mbpo.py": ([*MBPO_SMOKE, "--total-timesteps", "201", "--eval-episodes", "0"], "actor", "Hopper-v5")}


@pytest.mark.parametrize("script", SHORT)
def test_bad_checkpoints_are_refused_before_anything_runs(tmp_path, script):
    flags, network, other_env = SHORT[script]
    flags = [*flags, "--save-model"]
    run_in_process(script, tmp_path, *flags, "--run-name", "c")
    good = tmp_path / "runs" / "c" / f"{script[:-3]}.pt"
    state = torch.load(good, weights_only=True)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    other = "maper_rainbow.py" if script != "maper_rainbow.py" else "maper_sac.py"
    def with_checksum(changed):  # a checkpoint as a script would have written it
        return dict(changed, checksum=common.checkpoint.checksum(changed))

    other_script = tmp_path / "other.pt"
    torch.save(with_checksum(dict(state, script=other)), other_script)
    older = tmp_path / "older.pt"  # made before --learning-rate was a flag
    torch.save(with_checksum(dict(state, args={k: v for k, v in state["args"].items() if k != "learning_rate"})), older)
    other_shapes = tmp_path / "shapes.pt"
    torch.save(with_checksum(dict(state, **{network: {k: v[:1] for k, v in state[network].items()}})), other_shapes)
    corrupt = tmp_path / "corrupt.pt"  # one weight changed on disk, its checksum the one written with the original
    first = next(iter(state[network]))
    torch.save(dict(state, **{network: dict(state[network], **{first: state[network][first] + 1})}), corrupt)
    env_id = flags[flags.index("--env-id") + 1]
    cases = [(garbage, [], "cannot read checkpoint"), (other_script, [], f"is a checkpoint of {other}"),
             (other_shapes, [], f"checkpoint's {network} does not fit"), (tmp_path / "none.pt", [], "no checkpoint at"),
             (good, ["--env-id", other_env], f"--env-id {env_id!r} (now {other_env!r})"),
             (good, ["--learning-rate", "0.01"], "--learning-rate"), (good, ["--run-name", "x"], "continues run 'c'"),
             (older, [], "before --learning-rate existed"),
             (corrupt, [], f"{corrupt} is corrupt: its content does not match the checksum written with it")]
    for i, (path, more, message) in enumerate(cases):
        cwd = tmp_path / f"case{i}"
        cwd.mkdir()
        with pytest.raises(SystemExit) as refused:  # fail(): exit status 1, the message on stderr
            run_in_process(script, cwd, *flags, "--resume", str(path), *more)
        assert message in str(refused.value.code), (message, refused.value.code)
        assert not (cwd / "runs").exists()  # nothing was started or written


# per script: where SHORT's run is checkpointed mid-episode (after learning started) and resumed from
RESUME_AT = {"maper_sac.py": 260, "maper_td3.py": 260, "maper_rainbow.py": 105, "maper_mbpo.py": 150}


@pytest.mark.parametrize("script", SHORT)
def test_resuming_the_same_checkpoint_twice_gives_the_same_run(tmp_path, monkeypatch, script):
    """The fresh episode a resume starts draws its start state (and the observation noise) from the saved random
    states, not from OS entropy: two resumes of one checkpoint are the same run, bit for bit, on CPU."""
    flags = [*SHORT[script][0], "--run-name", "c", "--save-buffer", "--checkpoint-frequency", str(RESUME_AT[script])]
    if script in SCRIPTS:  # a random start (Pendulum-v1) and NoisyTransitions' noise
        flags += ["--env-noise-std", "0.1"]
    (tmp_path / "a").mkdir()
    keep_checkpoints(monkeypatch, tmp_path)
    run_in_process(script, tmp_path / "a", *flags)
    monkeypatch.undo()
    finals = []
    for folder in ("b", "c"):
        (tmp_path / folder).mkdir()
        run_in_process(script, tmp_path / folder, *flags, "--resume", str(tmp_path / f"at{RESUME_AT[script]}.pt"))
        finals.append(torch.load(tmp_path / folder / "runs" / "c" / f"{script[:-3]}.pt", weights_only=True))
    assert finals[0]["global_step"] > RESUME_AT[script]
    assert_same_state(*finals, skip=("train_seconds", "/seconds/"))


@pytest.mark.parametrize("script", SCRIPTS)
def test_sigterm_writes_a_checkpoint_that_resumes(tmp_path, script):
    flags = [*SMOKE, "--total-timesteps", "100000", "--eval-episodes", "0", "--run-name", "t", "--checkpoint-frequency",
             "100", "--save-buffer"]
    path = tmp_path / "runs" / "t" / f"{script[:-3]}.pt"
    process = subprocess.Popen([sys.executable, str(ROOT / script), *flags], cwd=tmp_path, stderr=subprocess.PIPE,
                               text=True, env=dict(os.environ, TQDM_DISABLE="1"))
    deadline = time.time() + 120
    while time.time() < deadline and not (path.exists() and torch.load(path, weights_only=True)["iteration"] >= 300):
        time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 128 + signal.SIGTERM, stderr[-1500:]
    start, *lines = [line for line in stderr.splitlines() if script in line]  # the run's start line, then the stop's
    assert start.startswith(f"{script}: ") and start.endswith("steps; logs in runs/t")
    assert len(lines) == 1 and "stopped by SIGTERM" in lines[0] and f"--resume runs/t/{script[:-3]}.pt" in lines[0]
    assert "Traceback" not in stderr
    stopped_at = torch.load(path, weights_only=True)["iteration"]
    assert 300 <= stopped_at < 100000
    logged = scalars(tmp_path / "runs" / "t")  # the writer was closed: every window up to the stop is there
    assert len(logged["losses/qf_loss"]) == 2 * ((stopped_at // 50) - 4)  # two windows of 10 per burst after step 200
    run_script(script, tmp_path, *flags, "--total-timesteps", str(stopped_at + 100), "--resume", str(path))
    resumed = torch.load(path, weights_only=True)
    assert resumed["iteration"] == stopped_at + 100
    assert resumed["q_optimizer"]["state"][0]["step"] == 20 * ((stopped_at + 100) // 50 - 4)


@pytest.mark.parametrize("script", ["maper_rainbow.py", "maper_mbpo.py"])
def test_sigterm_stops_rainbow_and_mbpo_cleanly_with_a_checkpoint_that_resumes(tmp_path, script):
    flags, _, _ = SHORT[script]
    flags = [*flags, "--total-timesteps", "100000", "--run-name", "t", "--checkpoint-frequency", "10", "--save-buffer"]
    path = tmp_path / "runs" / "t" / f"{script[:-3]}.pt"
    process = subprocess.Popen([sys.executable, str(ROOT / script), *flags], cwd=tmp_path, stderr=subprocess.PIPE,
                               text=True, env=dict(os.environ, TQDM_DISABLE="1"))
    deadline = time.time() + 180  # until a checkpoint after learning started exists
    while time.time() < deadline and not (path.exists() and torch.load(path, weights_only=True)["global_step"] > 220):
        time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=180)
    assert process.returncode == 128 + signal.SIGTERM, stderr[-1500:]
    start, *lines = [line for line in stderr.splitlines() if script in line]  # the run's start line, then the stop's
    assert start.startswith(f"{script}: ") and start.endswith("steps; logs in runs/t")
    assert len(lines) == 1 and "stopped by SIGTERM" in lines[0] and f"--resume runs/t/{script[:-3]}.pt" in lines[0]
    assert "Traceback" not in stderr
    stopped_at = torch.load(path, weights_only=True)["global_step"]
    assert 220 < stopped_at < 100000
    run_script(script, tmp_path, *flags, "--total-timesteps", str(stopped_at + 20), "--resume", str(path))
    assert torch.load(path, weights_only=True)["global_step"] == stopped_at + 20


# Rainbow: Breakout (a random agent loses its 5 lives in a few hundred steps), checkpoints at every step, of
# which those on an episode boundary after learning starts are kept; no no-op starts, so that every
# episode starts from the same frame and a resumed run's fresh episode is the one the whole run played
RAINBOW = ["--env-id", "ALE/Breakout-v5", "--total-timesteps", "450", "--learning-starts", "100", "--n-step", "3",
           "--buffer-size", "300", "--batch-size", "8", "--hidden-size", "32", "--loss-window", "15", "--target-network-frequency", "50",
           "--eval-episodes", "0", "--no-cuda", "--run-name", "r", "--checkpoint-frequency", "1", "--save-buffer"]


def test_a_resumed_rainbow_run_logs_what_the_uninterrupted_run_logged(tmp_path, monkeypatch):
    atari_preprocessing = gym.wrappers.AtariPreprocessing
    monkeypatch.setattr(gym.wrappers, "AtariPreprocessing", lambda env, **kw: atari_preprocessing(env, **dict(kw, noop_max=0)))
    save = common.checkpoint.save

    def save_at_boundaries(state, path):  # a checkpoint a step is asked for; only those at an episode's end are kept
        at_boundary = state["replay"]["episode_step"] == 0 and state["global_step"] > 150
        if at_boundary or state["global_step"] == 450:  # (and the last: writing the others costs a minute of CI)
            save(state, path)
        if at_boundary:
            shutil.copy(path, tmp_path / f"at{state['global_step']}.pt")

    monkeypatch.setattr(common.checkpoint, "save", save_at_boundaries)
    (tmp_path / "a").mkdir()
    run_in_process("maper_rainbow.py", tmp_path / "a", *RAINBOW)
    boundaries = sorted(int(p.stem[2:]) for p in tmp_path.glob("at*.pt"))
    assert boundaries and boundaries[0] < 350, boundaries  # an episode ended (at 228), with steps to go after it
    (tmp_path / "b").mkdir()
    run_in_process("maper_rainbow.py", tmp_path / "b", *RAINBOW, "--resume", str(tmp_path / f"at{boundaries[0]}.pt"))
    whole, resumed = scalars(tmp_path / "a" / "runs" / "r"), scalars(tmp_path / "b" / "runs" / "r")
    for key in ("losses/qf_loss", "losses/td_error", "losses/reward_error", "charts/xi_r", "charts/clip_fraction",
                "losses/grad_norm_t", "charts/q_estimate"):
        assert len(resumed[key]) > 0 and resumed[key] == whole[key][-len(resumed[key]):], key
    final_whole = torch.load(tmp_path / "a" / "runs" / "r" / "maper_rainbow.pt", weights_only=True)
    final_resumed = torch.load(tmp_path / "b" / "runs" / "r" / "maper_rainbow.pt", weights_only=True)
    assert_same_state(final_whole, final_resumed, skip=("train_seconds", "/args/"))
    # the saved replay holds its written frames only, not the whole (buffer-size) storage behind them
    early = torch.load(tmp_path / f"at{boundaries[0]}.pt", weights_only=True)["replay"]
    frames = early["frames"]
    assert frames.shape[0] == early["size"] < early["capacity"]
    assert frames.untyped_storage().nbytes() == frames.nbytes


def test_a_resumed_mbpo_run_logs_what_the_uninterrupted_run_logged(tmp_path, monkeypatch):
    # MBPO takes only the envs it has a termination function for: Pendulum-v1 becomes the fixed-start one here
    monkeypatch.setitem(gym.registry, "Pendulum-v1", dataclasses.replace(gym.spec("Pendulum-v1"),
                                                                         entry_point=FixedStartPendulum))
    flags = [*MBPO_SMOKE, "--loss-window", "15", "--save-buffer", "--run-name", "m", "--checkpoint-frequency", "400"]
    (tmp_path / "a").mkdir()
    keep_checkpoints(monkeypatch, tmp_path)
    run_in_process("maper_mbpo.py", tmp_path / "a", *flags)
    (tmp_path / "b").mkdir()
    run_in_process("maper_mbpo.py", tmp_path / "b", *flags, "--resume", str(tmp_path / "at400.pt"))
    whole, resumed = scalars(tmp_path / "a" / "runs" / "m"), scalars(tmp_path / "b" / "runs" / "m")
    for key in ("losses/qf_loss", "losses/actor_loss", "charts/xi_r", "losses/model_train_loss",
                "losses/model_holdout_loss", "charts/model_pool_size", "charts/episodic_return"):
        assert len(resumed[key]) > 0 and resumed[key] == whole[key][-len(resumed[key]):], key
    assert len(resumed["losses/model_train_loss"]) == 2  # the model trained again at steps 401 and 501
    final_whole = torch.load(tmp_path / "a" / "runs" / "m" / "maper_mbpo.pt", weights_only=True)
    final_resumed = torch.load(tmp_path / "b" / "runs" / "m" / "maper_mbpo.pt", weights_only=True)
    assert_same_state(final_whole, final_resumed, skip=("/seconds/", "/args/"))


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_refused_priority_stops_the_run_in_one_line_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch, script):
    class DivergingBuffer(common.ReplayBuffer):  # the critic "diverges" at the 30th gradient step
        calls = 0

        def update_priorities(self, indices, sigma):
            DivergingBuffer.calls += 1
            super().update_priorities(indices, sigma * np.nan if DivergingBuffer.calls == 30 else sigma)

    monkeypatch.setattr(common, "ReplayBuffer", DivergingBuffer)
    with pytest.raises(SystemExit) as stopped:
        run_in_process(script, tmp_path, *SMOKE, "--replay", "per", "--model-heads", "none", "--eval-episodes", "0",
                       "--run-name", "d", "--checkpoint-frequency", "100")
    message = str(stopped.value.code)  # printed as the one line on stderr, exit status 1
    stem = script[:-3]
    assert message.startswith(f"{script}: stopped at step 300; the state at the error in runs/d/{stem}.error.pt, the "
                              f"last good checkpoint in runs/d/{stem}.pt: refusing to store 32 invalid priorities"), message
    assert "\n" not in message
    at_error = torch.load(tmp_path / "runs" / "d" / f"{stem}.error.pt", weights_only=True)
    assert at_error["global_step"] == 299  # the last finished step; the networks as they were at the error
    good = torch.load(tmp_path / "runs" / "d" / f"{stem}.pt", weights_only=True)
    assert good["global_step"] == 200  # the periodic checkpoint before the error, not replaced by it
    assert len(scalars(tmp_path / "runs" / "d")["losses/qf_loss"]) == 2  # the burst at 250 (two windows of 10)


@pytest.mark.parametrize("script", SCRIPTS)
def test_a_nan_loss_under_uniform_replay_stops_the_run_in_one_line_and_keeps_the_last_good_checkpoint(tmp_path,
                                                                                                  monkeypatch, script):
    """No priority is ever checked under uniform replay: the losses and the parameters are. At the 30th batch the
    rewards turn NaN; the update window ending there (step 300) logs NaN losses, and the run stops."""
    class NaNBuffer(common.ReplayBuffer):
        calls = 0

        def sample(self, batch_size, beta=1.0):
            NaNBuffer.calls += 1
            batch = super().sample(batch_size, beta)
            return batch._replace(rewards=batch.rewards * np.nan) if NaNBuffer.calls == 30 else batch

    monkeypatch.setattr(common, "ReplayBuffer", NaNBuffer)
    with pytest.raises(SystemExit) as stopped:
        run_in_process(script, tmp_path, *SMOKE, "--replay", "uniform", "--model-heads", "none", "--eval-episodes", "0",
                       "--run-name", "d", "--checkpoint-frequency", "100")
    message, stem = str(stopped.value.code), script[:-3]
    assert message.startswith(f"{script}: stopped at step 300; the state at the error in runs/d/{stem}.error.pt, the "
                              f"last good checkpoint in runs/d/{stem}.pt: losses/qf_loss") and "\n" not in message, message
    assert "became NaN or infinite by step 300: the network has diverged" in message
    good = torch.load(tmp_path / "runs" / "d" / f"{stem}.pt", weights_only=True)
    assert good["global_step"] == 200 and all(v.isfinite().all() for v in good["qf1"].values())


def test_a_diverged_network_is_never_saved_as_the_good_checkpoint():
    nets = dict(actor=torch.nn.Linear(2, 2), critic=torch.nn.Linear(2, 1), optimizer=None)
    common.checkpoint.check_finite_parameters(nets, 10)  # finite: nothing to say
    with torch.no_grad():
        nets["critic"].bias.fill_(float("inf"))
    with pytest.raises(common.checkpoint.Diverged, match="the parameters of critic became NaN or infinite by step 10"):
        common.checkpoint.check_finite_parameters(nets, 10)
    with pytest.raises(common.checkpoint.Diverged, match="losses/a, losses/c became NaN or infinite by step 3"):
        common.checkpoint.check_finite(dict(zip(["losses/a", "losses/b", "losses/c"], [np.nan, 1.0, -np.inf])), 3)
    assert issubclass(common.InvalidPriorities, common.checkpoint.Diverged)


def test_a_checksum_covers_every_tensor_and_value_and_survives_a_save_and_a_load(tmp_path):
    state = dict(script="s.py", args={"a": 1}, global_step=5, w=torch.arange(6.0).reshape(2, 3), flags=torch.ones(2).bool(),
                 python=(3, tuple(range(5)), None), nested={"x": [1, 2.5, "z"]})
    common.checkpoint.save(state, tmp_path / "s.pt")
    loaded = torch.load(tmp_path / "s.pt", weights_only=True)
    assert loaded["checksum"] == common.checkpoint.checksum(loaded) == common.checkpoint.checksum(dict(state, format=1))
    for change in (dict(w=state["w"] + 1e-7), dict(w=state["w"].reshape(3, 2)), dict(w=state["w"].double()),
                   dict(nested={"x": [1, 2.5, "y"]}), dict(global_step=6), dict(flags=torch.zeros(2).bool())):
        assert common.checkpoint.checksum(dict(loaded, **change)) != loaded["checksum"], change
    common.checkpoint.save(dict(state, global_step=6), tmp_path / "s.pt")  # the last good one moves aside
    assert common.checkpoint.verified_step(tmp_path / "s.pt") == 6
    assert common.checkpoint.verified_step(tmp_path / "s.prev.pt") == 5


def test_a_checkpoint_holds_the_filled_part_of_the_buffer_not_its_capacity(tmp_path):
    """600 transitions in a buffer of 1e6 (PER): the checkpoint holds them and their tree's leaves, not the 1e6 rows
    nor the 2 x 2^20 nodes of each tree (39 MB before; the networks here are a few KB)."""
    flags = [*SMOKE, "--buffer-size", "1000000", "--replay", "per", "--model-heads", "none", "--save-model",
             "--save-buffer", "--run-name", "s", "--eval-episodes", "0"]
    run_in_process("maper_sac.py", tmp_path, *flags)
    path = tmp_path / "runs" / "s" / "maper_sac.pt"
    assert path.stat().st_size < 2_000_000, path.stat().st_size
    buffer = torch.load(path, weights_only=True)["buffer"]
    assert buffer["size"] == 600 and buffer["leaves"].shape == (600,) and buffer["obs"].shape[0] == 600


def test_random_states_of_numpy_and_torch_generators_round_trip_and_a_missing_one_is_named():
    numpy_gen, torch_gen = np.random.default_rng(1), torch.Generator().manual_seed(2)
    saved = common.checkpoint.rng_states(buffer=numpy_gen, buffer_indices=torch_gen)
    expected = numpy_gen.random(3), torch.randint(100, (3,), generator=torch_gen)
    common.checkpoint.set_rng_states(saved, buffer=numpy_gen, buffer_indices=torch_gen)
    np.testing.assert_array_equal(numpy_gen.random(3), expected[0])
    assert torch.equal(torch.randint(100, (3,), generator=torch_gen), expected[1])
    with pytest.raises(common.checkpoint.CheckpointError, match="no random state for model_pool_indices"):
        common.checkpoint.set_rng_states(saved, buffer=numpy_gen, model_pool_indices=torch_gen)


def test_a_stop_signal_is_noted_once_and_only_ctrl_c_after_it_stops_at_once():
    """A cluster may send SIGUSR2, then SIGTERM, and a sweep driver forwards another: the run notes the first and
    goes on to its checkpoint; a person's Ctrl-C after a first signal stops it at once."""
    code = ("import os, signal, time\nfrom common.checkpoint import StopSignals\nwith StopSignals() as stop:\n"
            "    for s in (signal.SIGUSR2, signal.SIGTERM, signal.SIGHUP, signal.SIGTERM):\n"
            "        os.kill(os.getpid(), s)\n        time.sleep(0.05)\n"
            "    print(stop.received, stop.exit_code, flush=True)\n"
            "    os.kill(os.getpid(), signal.SIGINT)\n    time.sleep(2)\n    print('not stopped', flush=True)\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.stdout == "SIGUSR2 140\n" and result.returncode == -signal.SIGINT, (result.stdout, result.stderr)


def test_an_error_state_that_cannot_be_saved_does_not_hide_the_first_error(capsys):
    """After a sticky CUDA error the error checkpoint's own copy raises too: one line says so, and the run's line
    names the first error's state as not saved (the script then raises the first error, not this one)."""
    def sticky():
        raise RuntimeError("CUDA error: device-side assert triggered")

    assert common.checkpoint.save_at_error(sticky, "maper_sac.py") is False
    assert common.checkpoint.save_at_error(lambda: None, "maper_sac.py") is True
    assert "maper_sac.py: the state at the error could not be saved (RuntimeError: CUDA error" in capsys.readouterr().err
    line = common.checkpoint.where_stopped("maper_sac.py", 7, "runs/r/maper_sac.pt", error_saved=False)
    assert line.startswith("maper_sac.py: stopped at step 7; the state at the error not saved, ")


def test_the_lifecycle_saves_when_due_at_an_error_and_at_the_end_and_always_closes(tmp_path, capsys):
    """common.checkpoint.Lifecycle by hand: two env steps an iteration, a checkpoint every 4 steps; an error in
    iteration 4 saves the state after iteration 3 to the error file and names step 8; a final save that finds the
    network diverged ends in one line; a stop signal saves and exits 128 + its number; the logs are closed each time."""
    saves, closed = [], []

    def save(iteration, path):
        saves.append((iteration, os.path.basename(path)))

    def lifecycle(**kw):
        return common.checkpoint.Lifecycle("s.py", save, str(tmp_path / "s.pt"), True, 4, 0, 5, 2,
                                           close=(lambda: closed.append(1),), **kw)

    with pytest.raises(RuntimeError, match="boom"), lifecycle() as run:
        for iteration in range(1, 6):
            if iteration == 4:
                raise RuntimeError("boom")
            run.save_if_due(iteration)
    assert saves == [(2, "s.pt"), (3, "s.error.pt")] and closed == [1]  # steps 4 and 8 due; 6 not
    assert "s.py: stopped at step 8; the state at the error in " in capsys.readouterr().err

    saves.clear()

    def diverged(iteration, path):
        saves.append((iteration, os.path.basename(path)))
        if path.endswith("s.pt"):
            raise common.checkpoint.Diverged("the parameters of actor became NaN")

    run = common.checkpoint.Lifecycle("s.py", diverged, str(tmp_path / "s.pt"), True, 0, 0, 5, 2)
    with pytest.raises(SystemExit) as stopped, run:
        for iteration in range(1, 6):
            run.save_if_due(iteration)
    assert saves == [(5, "s.pt"), (5, "s.error.pt")]  # no periodic save (frequency 0); the final one refused
    assert str(stopped.value.code).startswith("s.py: stopped at step 10; the state at the error in ")
    assert str(stopped.value.code).endswith(": the parameters of actor became NaN")

    saves.clear()
    with pytest.raises(SystemExit) as stopped, lifecycle() as run:
        for iteration in range(1, 6):
            if iteration == 3:
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
            run.save_if_due(iteration)
            if run.stop:
                break
    assert stopped.value.code == 128 + signal.SIGTERM and saves == [(2, "s.pt"), (3, "s.pt")] and closed == [1, 1]
    assert "s.py: stopped by SIGTERM at step 6; resume with --resume " in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) != run._signals._handle  # the handlers given back
