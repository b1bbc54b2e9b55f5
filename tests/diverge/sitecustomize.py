"""Loaded at start-up by a test's runs (PYTHONPATH): the critic "diverges" once. When the buffer first holds
DIVERGE_AT_STEP transitions, one batch of priorities turns NaN (the script refuses them and stops), and the file
DIVERGE_MARKER is written, so that the retry, resumed from an earlier checkpoint, does not diverge again."""

import os

if os.environ.get("DIVERGE_AT_STEP"):
    import common

    update = common.ReplayBuffer.update_priorities

    def update_priorities(self, indices, sigma):
        if self.size >= int(os.environ["DIVERGE_AT_STEP"]) and not os.path.exists(os.environ["DIVERGE_MARKER"]):
            open(os.environ["DIVERGE_MARKER"], "w").close()
            sigma = sigma * float("nan")
        update(self, indices, sigma)

    common.ReplayBuffer.update_priorities = update_priorities
