"""Loss statistics of range-Doppler maps, differentiable (torch), and the loss.

Every statistic is taken on maps [F, R, D] in dB aligned by their floor, as in
:mod:`simtest.compare_real` (floor = median of the floor region, range bins [R/16, 7R/8), every
Doppler bin), so a real map's arbitrary dB reference drops out. None needs pixel-exact geometry:

- ``range_median`` [R]: per range bin, the median over frames and Doppler bins (compare-real's
  range profile).
- ``range_energy`` [R]: per range bin, 10 log10 of the mean linear power over frames and Doppler
  bins: the range profile of the energy, which sees returns that fill few Doppler bins (a static
  radar's clutter, the coupling) where the median does not.
- ``floor_quantiles`` [5]: the 5, 25, 75 and 95 % quantiles of the floor region's cells and their
  mean (the differentiable form of compare-real's floor histogram: its inverse CDF at five points).
- ``doppler_median`` [D]: per Doppler bin, the median over frames and the floor region's range bins.
- ``reflectors`` [n]: per range window [m], 10 log10 of the power summed over its cells (mean over
  frames): the power of the reflectors in it.

Medians and quantiles interpolate linearly between order statistics (numpy's default), so their
derivative reaches the one or two cells that define them. The loss is the sum over the chosen
statistics of the mean squared difference [dB^2] to the target's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATISTICS = ("range_median", "range_energy", "floor_quantiles", "doppler_median", "reflectors")
DEFAULT_STATISTICS = ("range_median", "range_energy", "floor_quantiles")
QUANTILES = (0.05, 0.25, 0.75, 0.95)


@dataclass(frozen=True)
class StatSpec:
    """Which statistics the loss compares, with the range windows of ``reflectors`` (range bins)."""

    names: tuple[str, ...] = DEFAULT_STATISTICS
    reflector_bins: tuple[tuple[int, int], ...] = field(default_factory=tuple)


def floor_rows(n_range: int) -> slice:
    return slice(n_range // 16, 7 * n_range // 8)


def statistics(rdm_db, spec: StatSpec) -> dict:
    """The statistics of the module doc for maps [F, R, D] dB (a torch tensor or an array) -> tensors."""
    import torch

    x = torch.as_tensor(rdm_db, dtype=torch.float64)
    F, R, D = x.shape
    rows = floor_rows(R)
    floor = torch.quantile(x[:, rows, :].reshape(-1), 0.5)
    x = x - floor
    region = x[:, rows, :].reshape(-1)
    out = {"floor_db": floor}
    lin = torch.pow(10.0, x / 10.0)
    if "range_median" in spec.names:
        out["range_median"] = torch.quantile(x.permute(1, 0, 2).reshape(R, -1), 0.5, dim=1)
    if "range_energy" in spec.names:
        out["range_energy"] = 10 * torch.log10(lin.mean(dim=(0, 2)))
    if "floor_quantiles" in spec.names:
        q = torch.quantile(region, torch.tensor(QUANTILES, dtype=torch.float64))
        out["floor_quantiles"] = torch.cat([q, (10 * torch.log10(torch.pow(10.0, region / 10).mean()))[None]])
    if "doppler_median" in spec.names:
        out["doppler_median"] = torch.quantile(x[:, rows, :].permute(2, 0, 1).reshape(D, -1), 0.5, dim=1)
    if "reflectors" in spec.names:
        if not spec.reflector_bins:
            out["reflectors"] = torch.zeros(0, dtype=torch.float64)
        else:
            out["reflectors"] = torch.stack([10 * torch.log10(lin[:, r0:r1, :].sum(dim=(1, 2)).mean())
                                             for r0, r1 in spec.reflector_bins])
    return out


def loss(sim: dict, target: dict, spec: StatSpec):
    """Sum over ``spec.names`` of the mean squared difference [dB^2]; and the terms."""
    import torch

    terms = {}
    for name in spec.names:
        d = sim[name] - torch.as_tensor(np.asarray(target[name]), dtype=torch.float64)
        terms[name] = (d * d).mean() if d.numel() else torch.zeros((), dtype=torch.float64)
    return sum(terms.values()), terms


def as_lists(stats: dict) -> dict:
    """Tensors -> plain lists / floats (JSON)."""
    out = {}
    for k, v in stats.items():
        a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
        out[k] = a.tolist() if a.ndim else float(a)
    return out
