"""The fused Adam of SAC, TD3 and MBPO computes what the plain Adam computes: the same run with torch's
plain Adam (the learning rate, all else torch's defaults) ends with the same weights. (The one-kernel
target update, `soft_update`, is checked against theta' + tau (theta - theta') at every step of the
loops in test_loops.py.)"""

import pytest
import torch

from helpers import SMOKE, run_in_process
from test_mbpo import SMOKE as MBPO_SMOKE

SCRIPTS = ["maper_sac.py", "maper_td3.py", "maper_mbpo.py"]



def plain_adam(monkeypatch):
    """torch.optim.Adam with the learning rate only: torch's default (for-each) implementation."""
    adam = torch.optim.Adam

    def plain(params, lr, **ignored):
        return adam(params, lr=lr)

    monkeypatch.setattr(torch.optim, "Adam", plain)


@pytest.mark.parametrize("script", SCRIPTS)
def test_fused_adam_ends_where_plain_adam_ends(tmp_path, monkeypatch, script, replay="maper"):  # MaCN: all heads
    flags = [*(MBPO_SMOKE if script == "maper_mbpo.py" else SMOKE), "--replay", replay, "--seed", "5",
             "--save-model", "--run-name", "r"]
    for run in ("fast", "plain"):
        (tmp_path / run).mkdir()
    run_in_process(script, tmp_path / "fast", *flags)
    with monkeypatch.context() as patch:
        plain_adam(patch)
        run_in_process(script, tmp_path / "plain", *flags)
    fast, plain = (torch.load(tmp_path / run / "runs" / "r" / f"{script[:-3]}.pt", weights_only=True)
                   for run in ("fast", "plain"))
    networks = [name for name in ("actor", "actor_target", "qf1", "qf2", "qf1_target", "qf2_target") if name in fast]
    assert {"qf1_target", "qf1"} <= set(networks)
    for name in networks:
        assert fast[name].keys() == plain[name].keys()
        for key, value in fast[name].items():
            # the same update up to float rounding (the fused kernel orders its arithmetic differently)
            torch.testing.assert_close(value, plain[name][key], rtol=1e-4, atol=1e-5, msg=f"{name}.{key}")
    for name in ("q_optimizer", "actor_optimizer"):
        assert fast[name]["param_groups"][0].get("fused") is True and not plain[name]["param_groups"][0].get("fused")
