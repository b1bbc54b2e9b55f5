"""A run's logs: the TensorBoard writer (and Weights & Biases with --track), and the training statistics of each
loop, each gradient step's named statistics summed on the device over an update window of the loss weights, read back
once at the window's end and written with the window's other scalars (no host-device round trip per step)."""

import torch
from torch.utils.tensorboard import SummaryWriter

from common.checkpoint import check_finite


class WindowSums:
    """The sums of each step's statistics ({name: 0-d tensor}) since the window began; `sums` is what a checkpoint
    saves (a stacked tensor, or None at a window's start)."""

    def __init__(self, sums: torch.Tensor | None = None):
        self.sums, self.names = sums, None

    @torch.no_grad()
    def add(self, stats: dict) -> None:
        row = torch.stack(list(stats.values()))
        self.names = list(stats)
        self.sums = row if self.sums is None else self.sums.add_(row)

    def means(self, steps: int) -> dict:
        """The window's means by name, read from the device (the one read-back of a window); a new window begins."""
        means = dict(zip(self.names, (self.sums / steps).tolist()))
        self.sums = None
        return means


def log_window(writer, step: int, means: dict, scalars: dict) -> None:
    """Write a window's means, NaN or inf in any of them ending the run as diverged (in every mode), and the other
    scalars of the window's end ({tag: float})."""
    check_finite(means, step)
    for tag, value in {**means, **scalars}.items():
        writer.add_scalar(tag, value, step)


def open_writer(args, run_name: str, purge_step: int | None = None) -> SummaryWriter:
    """The run's TensorBoard writer on runs/{run_name}, the flags as its first text; with --track, Weights & Biases
    mirrors it. `purge_step`: a resumed run drops whatever its earlier run logged from that step on."""
    if args.track:
        import wandb

        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, save_code=True)
    writer = SummaryWriter(f"runs/{run_name}", purge_step=purge_step)
    table = "\n".join(f"|{name}|{value}|" for name, value in vars(args).items())
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
    return writer
