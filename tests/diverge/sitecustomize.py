"""Loaded at start-up by a test's runs (PYTHONPATH): a run that misbehaves once, for tests of run.py's retries.

DIVERGE_AT_STEP: when the buffer first holds that many transitions, one batch of priorities turns NaN (the
script refuses them and stops), and the file DIVERGE_MARKER is written, so that the retry, resumed from an
earlier checkpoint, does not diverge again.
DIVERGE_LOSS_AT_STEP: the same through the losses, for any replay mode: when the buffer first holds that many
transitions, one sampled batch's rewards turn NaN (and DIVERGE_MARKER is written).
SLOW_MARKER: until that file exists, every priority update sleeps 500 ms, so the run cannot finish within a short
cluster time limit; the file is written when the slow process exits, so the retry runs at full speed.
"""

import atexit
import os
import time

if os.environ.get("DIVERGE_AT_STEP") or os.environ.get("DIVERGE_LOSS_AT_STEP") or os.environ.get("SLOW_MARKER"):
    import common

    update = common.ReplayBuffer.update_priorities
    slow = bool(os.environ.get("SLOW_MARKER")) and not os.path.exists(os.environ["SLOW_MARKER"])
    if slow:
        atexit.register(lambda: open(os.environ["SLOW_MARKER"], "w").close())

    def update_priorities(self, indices, sigma):
        at = os.environ.get("DIVERGE_AT_STEP")
        if at and self.size >= int(at) and not os.path.exists(os.environ["DIVERGE_MARKER"]):
            open(os.environ["DIVERGE_MARKER"], "w").close()
            sigma = sigma * float("nan")
        if slow:
            time.sleep(0.5)
        update(self, indices, sigma)

    common.ReplayBuffer.update_priorities = update_priorities

    sample = common.ReplayBuffer.sample

    def sample_once_nan(self, batch_size, beta=1.0):
        batch = sample(self, batch_size, beta)
        at = os.environ.get("DIVERGE_LOSS_AT_STEP")
        if at and self.size >= int(at) and not os.path.exists(os.environ["DIVERGE_MARKER"]):
            open(os.environ["DIVERGE_MARKER"], "w").close()
            batch = batch._replace(rewards=batch.rewards * float("nan"))
        return batch

    common.ReplayBuffer.sample = sample_once_nan
