"""The one fully connected network every script and variant builds on (critics, actors, LfIW's ratio, the
shaping models)."""

import torch.nn as nn


def mlp(in_dim: int, hidden_sizes, out_dim: int) -> nn.Sequential:
    """Linear layers of `hidden_sizes` widths, each followed by a ReLU, then a linear output of `out_dim`."""
    layers, width = [], in_dim
    for size in hidden_sizes:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    return nn.Sequential(*layers, nn.Linear(width, out_dim))
