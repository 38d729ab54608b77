"""Losses: binary focal loss for the generator and the adversarial terms (Luc et al. 2016).

Focal loss (Lin et al. 2017) on per-cell logits z with labels y in {0, 1}, p = sigmoid(z):

    FL = - alpha_t (1 - p_t)**gamma log(p_t),   p_t = p if y else 1 - p,   alpha_t = alpha if y else 1 - alpha

averaged over all cells. Targets are a few percent of the RD cells; gamma > 0 stops the many
easy noise cells from dominating the gradient, alpha weights the rare positives.

Adversarial objective (non-saturating GAN, as in Luc et al. for semantic segmentation): the
critic D sees (features, label map) and is trained to output 1 for label matrices and 0 for the
generator's probability maps; the generator adds ``adv_weight * BCE(D(x, p), 1)`` to its focal
loss. A critic could tell hard 0/1 labels from soft probabilities without looking at the RDM, so
the label maps it sees are Luc et al.'s "scaled" encoding (:func:`scaled_labels`): each cell's
label is moved to the generator's probability wherever the generator is already more confident
than ``tau``; what remains to be told apart is where the generator is wrong.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["critic_loss", "focal_loss", "generator_adversarial_loss", "scaled_labels"]


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.75, gamma: float = 2.0,
               weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean binary focal loss.

    Args:
        logits: [...] per-cell logits.
        target: [...] labels in {0, 1} (float).
        alpha: weight of the positive class, in [0, 1] (1 - alpha for the negatives).
        gamma: focusing exponent, >= 0 (0 gives alpha-weighted cross-entropy).
        weight: [...] optional per-cell weights (e.g. more weight on the rare moving-target cells).

    Returns:
        scalar loss.
    """
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p = torch.sigmoid(logits)
    p_t = torch.where(target > 0.5, p, 1.0 - p)
    alpha_t = torch.where(target > 0.5, torch.full_like(p, alpha), torch.full_like(p, 1.0 - alpha))
    loss = alpha_t * (1.0 - p_t).pow(gamma) * bce
    return (loss if weight is None else loss * weight).mean()


def scaled_labels(target: torch.Tensor, prob: torch.Tensor, tau: float = 0.9) -> torch.Tensor:
    """Luc et al.'s scaled label encoding for the critic, binary case.

    A positive cell gets ``max(tau, p)``, a negative cell ``min(1 - tau, p)``: the label keeps the
    generator's value where the generator is right and confident beyond ``tau``.

    Args:
        target: [...] labels in {0, 1}.
        prob: [...] generator probabilities (detached by the caller).
        tau: confidence level in (0.5, 1].
    """
    return torch.where(target > 0.5, torch.clamp(prob, min=tau), torch.clamp(prob, max=1.0 - tau))


def critic_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> torch.Tensor:
    """Critic's BCE: label maps are real (1), generator maps fake (0)."""
    return (F.binary_cross_entropy_with_logits(real_logits, torch.ones_like(real_logits))
            + F.binary_cross_entropy_with_logits(fake_logits, torch.zeros_like(fake_logits)))


def generator_adversarial_loss(fake_logits: torch.Tensor) -> torch.Tensor:
    """Non-saturating generator term: make the critic call the generator's map real."""
    return F.binary_cross_entropy_with_logits(fake_logits, torch.ones_like(fake_logits))
