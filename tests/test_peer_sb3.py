"""benchmarks/reports/peer_sb3.py, Stable-Baselines3 beside our SAC and TD3. SB3 lives in its own environment
(benchmarks/reports/requirements-sb3.txt, ../venv-sb3 beside the repository); without it these tests are skipped."""

import json
import re
import subprocess

import pytest

from conftest import ROOT

import aggregate  # benchmarks/ is on the path: pytest.ini

SB3_PYTHON = ROOT.parent / "venv-sb3" / "bin" / "python"
pytestmark = pytest.mark.skipif(not SB3_PYTHON.exists(), reason="no Stable-Baselines3 environment at ../venv-sb3")


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_sb3_runs_are_recorded_as_one_more_mode_with_our_evaluations(tmp_path, algo):
    command = [str(SB3_PYTHON), str(ROOT / "benchmarks" / "reports" / "peer_sb3.py"), "--algo", algo, "--env-id", "Pendulum-v1",
               "--seeds", "1", "--total-timesteps", "400", "--learning-starts", "200", "--eval-frequency", "300",
               "--eval-episodes", "2", "--out", str(tmp_path)]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads((tmp_path / "records" / "Pendulum-v1__sb3__1.json").read_text())
    assert record["mode"] == "sb3" and record["returncode"] == 0 and record["packages"]["stable-baselines3"]
    assert [step for step, _ in record["curve"]] == [300, 400]  # every --eval-frequency steps, and at the end
    assert all(-2000 < value < 0 for _, value in record["curve"])  # Pendulum's returns: 200 steps of cost
    assert record["sb3_settings"]["gamma"] == "0.98" and record["sb3_settings"]["train_freq"] == "64"
    assert aggregate.load_scores(tmp_path) == {("Pendulum-v1", "sb3"): {1: record["curve"][-1][1]}}
    again = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "done already" in again.stdout
    refused = subprocess.run([*command[:-2], "--eval-episodes", "3", "--out", str(tmp_path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=600)
    assert refused.returncode != 0 and "was made with another command" in refused.stderr


STEP_CHECK = [str(SB3_PYTHON), str(ROOT / "benchmarks" / "diagnostics" / "peer_step_check.py"), "--env-id"]


def step_check_gaps(*flags, env_id="HopperBulletEnv-v0") -> tuple:
    """benchmarks/diagnostics/peer_step_check.py's gaps after each burst (a list of numbers per burst), and its output."""
    result = subprocess.run([*STEP_CHECK, env_id, *flags], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    bursts = [line for line in result.stdout.splitlines() if line.startswith("burst ")]
    return [[float(x) for x in re.findall(r"\d\.\de[-+]\d\d", line)] for line in bursts], result.stdout


def test_our_td3_updates_and_sb3s_give_the_same_weights_from_the_same_start_and_batches():
    gaps, out = step_check_gaps("--bursts", "2", "--double")
    assert len(gaps) == 2 and all(len(g) == 6 for g in gaps), out
    # Adam moves a weight by up to lr = 1e-3 a step: 128 steps apart, a wrong line (the actor on the odd steps,
    # another gamma) leaves gaps of 1e-3 to 3e-2; float64 rounding alone leaves ~1e-15 (float32's: ~1e-7)
    assert max(max(g) for g in gaps) < 1e-12, out
    # SB3's actor evaluated both ways from the same start states: the same up to SB3's rescaling of its action
    # to the bounds (<= 1e-7, amplified by the episode: 0.07% measured); starts one seed off move it by 2%
    found = re.search(r"by maper_td3\.py (\S+), by peer_sb3\.py \(SB3's predict\) (\S+)", out)
    ours, theirs = map(float, found.groups())
    assert abs(ours - theirs) < 0.005 * abs(theirs), out
    refused = subprocess.run([*STEP_CHECK, "Pendulum-v1"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert refused.returncode != 0 and "not in [-1, 1]" in refused.stderr


def test_our_sac_update_is_sb3s_in_float64_once_it_takes_sb3s_two_loss_forms():
    # with SB3's critic-loss halving and its log(alpha) temperature loss on our side, 64 steps in float64 leave
    # rounding alone (~1e-15; a wrong line, e.g. the max of the twin targets, leaves 1e-3 and more)
    gaps, out = step_check_gaps("--algo", "sac", "--bursts", "1", "--eval-episodes", "1", "--double", "--sb3-losses")
    assert len(gaps) == 1 and len(gaps[0]) == 6 and max(gaps[0]) < 1e-12, out
    # our own losses, as maper_sac.py has them: the two forms are differences the check sees (1e-3 after 64 steps)
    gaps, out = step_check_gaps("--algo", "sac", "--bursts", "1", "--eval-episodes", "1", "--double")
    assert max(gaps[0]) > 1e-4 and gaps[0][-1] > 1e-5, out  # the last: log alpha


QUIET_WARMUP = """
import sys; sys.path.insert(0, "benchmarks/reports")
import gymnasium as gym, numpy as np, torch
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
import peer_sb3
for name, algorithm in [("sb3", TD3), ("quiet", peer_sb3.td3_with_quiet_warmup())]:
    model = algorithm("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=300, gradient_steps=0, seed=1, device="cpu",
                      action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)))
    model.learn(400)
    actions, obs = model.replay_buffer.actions[:400, 0, 0], model.replay_buffer.observations[:400, 0]
    with torch.no_grad():
        policy = model.actor(torch.as_tensor(obs[300:])).numpy()[:, 0]
    print(name, int(np.sum(np.abs(actions[:300]) == 1.0)), float(np.std(actions[300:] - policy)))
"""


def test_quiet_warmup_takes_the_noise_off_sb3s_random_actions_only():
    result = subprocess.run([str(SB3_PYTHON), "-c", QUIET_WARMUP], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = {name: (int(clipped), float(std)) for name, clipped, std in (line.split() for line in result.stdout.split("\n")
                                                                         if line)}
    # SB3's way: uniform actions in [-1, 1] plus N(0, 0.1), clipped, so ~4% of 300 sit at a bound; ours: none
    assert rows["sb3"][0] >= 3 and rows["quiet"][0] == 0, rows
    # past learning_starts both add the noise to the (untrained, so fixed) policy's action: std ~0.1
    assert all(0.07 < std < 0.13 for _, std in rows.values()), rows
