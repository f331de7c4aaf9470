"""Small building blocks shared by the agents."""

from __future__ import annotations

import torch
from torch import nn


def mlp(sizes: list[int], activate_last: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or activate_last:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class BoxNormalizer(nn.Module):
    """Maps a box [low, high] to [-1, 1]; the bounds are buffers, so they travel with the weights."""

    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("low", low.clone().float())
        self.register_buffer("high", high.clone().float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 2.0 * (x - self.low) / (self.high - self.low) - 1.0

    def affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(scale, shift) with forward(x) = x * scale + shift, to fold into a following layer."""
        scale = 2.0 / (self.high - self.low)
        return scale, -1.0 - self.low * scale


def fold_input_affine(
    linear: nn.Linear, scale: torch.Tensor, shift: torch.Tensor, columns: slice
) -> tuple[torch.Tensor, torch.Tensor]:
    """The (weight.T, bias) of ``linear`` taking raw inputs where it took x * scale + shift on
    its input ``columns``: W (x s + c) + b = (W s) x + (W c + b)."""
    w = linear.weight[:, columns]
    return (w * scale).T, linear.bias + w @ shift


def center_skill(z: torch.Tensor) -> torch.Tensor:
    """Skills live in [0, 1]^d; networks see them in [-1, 1]^d.

    Inputs that are all positive make a freshly initialised skill_net map every z to nearly the
    same embedding, so all skills start rewarded for the same behaviour and can collapse.
    """
    return 2.0 * z - 1.0
