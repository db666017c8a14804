"""Classification and point-regression heads, one pair per decoder layer."""

from __future__ import annotations

import math

import torch
from torch import nn

from maptr_ros.model.attention import inverse_sigmoid


class ClassHead(nn.Module):
    """Class logits of an instance from the mean of its point-query features.

    ``[Linear, LayerNorm, ReLU] x 2 + Linear(num_classes)``; the last bias starts at the
    logit of a 0.01 prior so that the focal loss starts stable.
    """

    def __init__(self, embed_dims: int, num_classes: int, prior: float = 0.01) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, embed_dims),
            nn.LayerNorm(embed_dims),
            nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims),
            nn.LayerNorm(embed_dims),
            nn.ReLU(inplace=True),
            nn.Linear(embed_dims, num_classes),
        )
        nn.init.constant_(self.layers[-1].bias, -math.log((1.0 - prior) / prior))

    def forward(self, point_features: torch.Tensor) -> torch.Tensor:
        """``(B, N, Nv, C)`` -> logits ``(B, N, num_classes)``."""
        return self.layers(point_features.mean(2))


class PointHead(nn.Module):
    """Refined normalised points: ``sigmoid(MLP(features) + inverse_sigmoid(reference))``.

    ``[Linear, ReLU] x 2 + Linear(2)``.
    """

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, embed_dims),
            nn.ReLU(inplace=True),
            nn.Linear(embed_dims, embed_dims),
            nn.ReLU(inplace=True),
            nn.Linear(embed_dims, 2),
        )

    def forward(self, features: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """``features (B, Q, C)``, ``reference (B, Q, 2)`` in [0, 1] -> points ``(B, Q, 2)``."""
        delta = self.layers(features).float()
        return (delta + inverse_sigmoid(reference.float())).sigmoid()
