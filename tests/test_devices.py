"""Device placement without a GPU: the hot paths of every script run on PyTorch's `meta` device, where a tensor
made without `device=` (it lands on the CPU and the op refuses to mix them) or a data-dependent op (`.item()`,
boolean-mask indexing: each a read-back from a GPU) fails. What passes here runs on one device end to end."""

import sys
from collections import Counter
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from torch.overrides import TorchFunctionMode

import maper_mbpo as mbpo
import maper_rainbow as rainbow
import maper_sac as sac
import maper_td3 as td3
from common import Batch, checkpoint
from conftest import ROOT
from helpers import SMOKE, run_in_process

META = torch.device("meta")
B, OBS, ACT = 8, 3, 1


def batch_on(device, obs=OBS, act=ACT) -> Batch:
    return Batch(torch.randn(B, obs, device=device), torch.randn(B, act, device=device), torch.randn(B, device=device),
                 torch.randn(B, obs, device=device), torch.zeros(B, device=device), torch.ones(B, device=device),
                 torch.arange(B, device=device))


@pytest.mark.parametrize("module", [sac, td3, mbpo], ids=["sac", "td3", "mbpo"])
@pytest.mark.parametrize("heads", [(True, True), (False, False)], ids=["maper", "plain"])
def test_the_critic_step_and_the_priorities_stay_on_the_device(module, heads):
    space = gym.spaces.Box(-2, 2, (ACT,))
    actor = module.Actor(OBS, space, (16, 16)).to(META)
    q1, q2, t1, t2 = (module.MaCN(OBS, ACT, (16, 16), *heads).to(META) for _ in range(4))
    batch = batch_on(META)
    if module is td3:
        delta_q, squared, q_values = module.critic_errors(q1, q2, t1, t2, actor, batch, 0.98, "model", 0.2, 0.5)
    else:
        delta_q, squared, q_values = module.critic_errors(q1, q2, t1, t2, actor, torch.tensor(0.2, device=META), batch,
                                                          0.98, "model")
    xi = torch.ones(len(squared), device=META)
    loss = (xi * (batch.weights * squared).mean(2).sum(1)).sum()  # Eq. (5)
    loss.backward()
    assert q1.net[0].weight.grad.device == META and q_values.device == META
    for replay, per_priority in (("per", "abs"), ("per", "squared")) + ((("maper", "abs"),) if heads[0] else ()):
        sigma = module.priorities(delta_q, squared, xi, replay, per_priority)
        assert sigma.shape == (B,) and sigma.device == META


def test_rainbows_losses_and_projection_stay_on_the_device():
    args = rainbow.Args(hidden_size=16, model_hidden_size=8)
    net, target = (rainbow.MaCN(4, args, True, True).to(META) for _ in range(2))
    support = torch.linspace(args.v_min, args.v_max, args.num_atoms, device=META)
    batch = rainbow.NStepBatch(torch.zeros(B, rainbow.HISTORY, 84, 84, dtype=torch.uint8, device=META),
                               torch.zeros(B, dtype=torch.long, device=META), torch.randn(B, device=META),
                               torch.ones(B, device=META), torch.zeros(B, rainbow.HISTORY, 84, 84, dtype=torch.uint8,
                                                                       device=META),
                               torch.ones(B, device=META), None)
    probs = torch.softmax(torch.randn(B, args.num_atoms, device=META), 1)
    m = rainbow.project_distribution(batch.returns, batch.discounts, probs, support, args.v_min, args.v_max)
    assert m.shape == probs.shape and m.device == META
    errors, stats = rainbow.losses(net, target, batch, support, "real", args.v_min, args.v_max)
    (errors.mean(1).sum()).backward()
    xi = torch.ones(len(errors), device=META)
    assert rainbow.priorities(errors, xi, "maper").device == META and stats.device == META


def test_mbpos_model_step_and_loss_stay_on_the_device():
    model = mbpo.Ensemble(OBS, ACT, (16, 16), size=7).to(META)
    elites = torch.arange(5, device=META)
    reward, next_obs = mbpo.model_step(model, elites, torch.randn(B, OBS, device=META), torch.randn(B, ACT, device=META))
    assert reward.shape == (B,) and next_obs.shape == (B, OBS) and next_obs.device == META
    x, y = torch.randn(7, B, OBS + ACT, device=META), torch.randn(7, B, 1 + OBS, device=META)
    loss, nll = mbpo.model_loss(model, x, y, mbpo.MODEL_WEIGHT_DECAY[:3])
    loss.backward()
    assert model.weights[0].grad.device == META


def test_a_data_dependent_op_fails_on_meta():
    """The check can fail: the projection's old boolean-mask update, and a read-back, are refused on `meta`."""
    lower = torch.zeros(B, 4, dtype=torch.long, device=META)
    with pytest.raises(Exception):
        lower[lower == 0] -= 1
    with pytest.raises(Exception):
        torch.zeros((), device=META).item()


def test_checkpoints_hold_cpu_tensors_and_the_runs_own_gpu_state_only(tmp_path, monkeypatch):
    """A checkpoint is read on a machine with no GPU: its tensors are moved to the CPU before they are saved,
    whatever device they are on (a `meta` tensor stands in for a GPU's: torch.save writes one as it is, but it cannot
    be copied to the host, so the move is what fails), and only the run's device's RNG state is kept (not every
    visible GPU's)."""
    state = dict(script="x.py", args={}, global_step=1, w=torch.ones(3))
    with pytest.raises(NotImplementedError, match="Cannot copy out of meta tensor"):
        checkpoint.save(dict(state, w=torch.ones(3, device=META)), tmp_path / "c.pt")
    checkpoint.save(state, tmp_path / "c.pt")
    assert torch.load(tmp_path / "c.pt", weights_only=True)["w"].device.type == "cpu"
    called = []
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: called.append("all") or [])
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda device="cuda": called.append(str(device)) or torch.ones(16,
                        dtype=torch.uint8))
    assert "cuda" not in checkpoint.rng_states("cpu")  # a CPU run saves no GPU state
    assert checkpoint.rng_states("cuda:1")["cuda"].numel() == 16 and called == ["cuda:1"]


def test_a_resume_on_another_kind_of_device_reseeds_its_generators_with_one_line(tmp_path, capsys):
    """A CUDA generator's state (16 bytes) cannot go into a CPU generator (5,056): a run moved from --cuda to
    --no-cuda is reseeded from the saved state, said once, deterministically, and never a traceback."""
    checkpoint._SAID.clear()
    g = torch.Generator().manual_seed(1)
    saved = checkpoint.rng_states("cpu", buffer_indices=g)
    saved["generators"]["buffer_indices"] = torch.arange(16, dtype=torch.uint8)  # laid out as a CUDA generator's
    first, second = torch.Generator(), torch.Generator()
    checkpoint.set_rng_states(saved, buffer_indices=first)
    checkpoint.set_rng_states(saved, buffer_indices=second)
    assert torch.equal(torch.rand(3, generator=first), torch.rand(3, generator=second))  # the same reseeding
    err = capsys.readouterr().err
    assert err.count("the random state of buffer_indices was saved on another kind of device") == 1, err


class CountSyncs(TorchFunctionMode):
    """Counts, by the line of this repository that made it, every call that waits for a GPU and copies to the host:
    .item(), .tolist(), bool(), .cpu(), .numpy() (each a no-op or a cheap copy on the CPU, so they are counted here
    as they would cost there)."""

    SYNCS = {torch.Tensor.item, torch.Tensor.tolist, torch.Tensor.__bool__, torch.Tensor.cpu, torch.Tensor.numpy}

    def __init__(self):
        super().__init__()
        self.sites = Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func in self.SYNCS:
            frame = sys._getframe(1)
            while frame is not None and not (frame.f_code.co_filename.startswith(str(ROOT))
                                             and "/tests/" not in frame.f_code.co_filename):
                frame = frame.f_back
            if frame is not None:
                where = frame.f_code.co_name if frame.f_code.co_name != "<module>" else f"line {frame.f_lineno}"
                self.sites[f"{Path(frame.f_code.co_filename).name}:{where}"] += 1
        return func(*args, **(kwargs or {}))


# 100 env steps after learning starts and 400 gradient steps (bursts of 200 at steps 250 and 300): a site that ran once
# per gradient step ran 400 times, one per env step (the action to the env, the transition into the buffer) 100
SYNC_RUN = [*SMOKE, "--total-timesteps", "300", "--gradient-steps", "200", "--loss-window", "200", "--eval-episodes", "0",
            "--run-name", "s"]


@pytest.mark.parametrize("script", ["maper_sac.py", "maper_td3.py"])
@pytest.mark.parametrize("replay,heads,allowed", [("uniform", "none", set()),
                                                  ("per", "none", {"buffer.py:update_priorities"}),
                                                  ("maper", "both", {"buffer.py:update_priorities"})])
def test_the_gradient_step_reads_back_from_the_device_only_what_the_maths_needs(tmp_path, script, replay, heads, allowed):
    """The sync budget per gradient step: none under uniform replay; PER and MaPER read the new priorities back once
    (the sum tree lives on the host). A new .item() or .cpu() in the update fails here."""
    counter = CountSyncs()
    with counter:
        run_in_process(script, tmp_path, *SYNC_RUN, "--replay", replay, "--model-heads", heads)
    per_step = {site for site, n in counter.sites.items() if n >= 400}
    assert per_step == allowed, counter.sites.most_common(8)
    # one read-back a step, .cpu() then .numpy()
    assert counter.sites["buffer.py:update_priorities"] == (0 if replay == "uniform" else 2 * 400)


def test_a_run_checkpointed_on_a_gpu_resumes_on_the_cpu_with_one_line(tmp_path):
    """A SAC checkpoint whose buffer sampler's state is laid out as a CUDA generator's (what a --cuda run saves):
    resumed with --no-cuda, the run goes on, says once that it reseeded, and shows no traceback."""
    from helpers import run_script

    flags = [*SMOKE, "--replay", "uniform", "--model-heads", "none", "--save-model", "--save-buffer", "--run-name", "g",
             "--eval-episodes", "0"]
    run_script("maper_sac.py", tmp_path, *flags, "--total-timesteps", "300")
    path = tmp_path / "runs" / "g" / "maper_sac.pt"
    state = torch.load(path, weights_only=True)
    state["rng"]["generators"]["buffer_indices"] = torch.arange(16, dtype=torch.uint8)
    state.pop("checksum")
    torch.save(dict(state, checksum=checkpoint.checksum(state)), path)
    result = run_script("maper_sac.py", tmp_path, *flags, "--total-timesteps", "400", "--resume", str(path))
    assert result.stderr.count("the random state of buffer_indices was saved on another kind of device") == 1
    assert "Traceback" not in result.stderr and "done: 400 steps" in result.stderr


@pytest.mark.parametrize("replay,heads", [("uniform", "none"), ("maper", "both")])  # per reads back as maper does
def test_mbpos_sac_update_reads_back_only_the_new_priorities(tmp_path, replay, heads):
    """MBPO's SAC update (tests/test_mbpo.py's smoke run with 4 updates per step: 1,600 updates, 400 env steps after
    learning starts, each reading its action back twice, the model trained 4 times): no read-back under uniform
    replay; PER and MaPER read the batch's new priorities back once, one line for both pools (.cpu(), .numpy())."""
    from test_mbpo import SMOKE as MBPO_SMOKE

    flags = list(MBPO_SMOKE)
    flags[flags.index("--updates-per-step") + 1] = "4"
    counter = CountSyncs()
    with counter:
        run_in_process("maper_mbpo.py", tmp_path, *flags, "--eval-episodes", "0", "--run-name", "s",
                       "--replay", replay, "--model-heads", heads)
    per_update = {site for site, n in counter.sites.items() if n >= 1600}
    readback = "maper_mbpo.py:update"  # its one read-back: sigma = priorities(...).cpu().numpy()
    assert per_update == (set() if replay == "uniform" else {readback}), counter.sites.most_common(8)
    assert counter.sites[readback] == (0 if replay == "uniform" else 2 * 1600)


@pytest.mark.parametrize("replay,heads", [("maper", "both")])  # uniform: the act's read-back alone
def test_rainbows_gradient_step_reads_back_only_the_action_and_the_new_priorities(tmp_path, replay, heads):
    """Rainbow (tests/test_rainbow.py's smoke run: 200 env steps after learning starts, one gradient step each): one
    read-back per env step for the greedy action the env needs, and under PER/MaPER one for the new priorities; the
    once-per-window gradient norms and losses do not reach the budget."""
    from test_rainbow import SMOKE as RAINBOW_SMOKE

    counter = CountSyncs()
    with counter:
        run_in_process("maper_rainbow.py", tmp_path, *RAINBOW_SMOKE, "--eval-episodes", "0", "--run-name", "s",
                       "--replay", replay, "--model-heads", heads)
    per_step = {site for site, n in counter.sites.items() if n >= 200}
    allowed = {"maper_rainbow.py:act"} | ({"maper_rainbow.py:update_priorities"} if replay != "uniform" else set())
    assert per_step == allowed, counter.sites.most_common(8)
    assert counter.sites["maper_rainbow.py:update_priorities"] == (0 if replay == "uniform" else 2 * 200)
