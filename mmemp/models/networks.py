"""The generator (a U-Net over the range-Doppler grid) and the discriminator of (RDM, label) pairs.

Tensors are [B, C, R, D]: batch, channels, range bins, Doppler bins (zero Doppler at ``D // 2``).
Doppler is periodic (a velocity past +v_max reads as -v_max), so every convolution pads the
Doppler axis circularly and the range axis with zeros. Both networks append two coordinate
channels (CoordConv): range ``r / n_range`` in [0, 1) and Doppler ``(d - D/2) / (D/2)`` in
[-1, 1), so a filter can learn that, e.g., the road's clutter sits near zero Doppler or that
SNR falls with range. The generator can run on range crops: ``range_start`` places the crop's
coordinates in the full map.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["Discriminator", "UNetGenerator", "coordinate_channels"]


def coordinate_channels(batch: int, n_range: int, n_doppler: int, range_start: int, n_range_total: int,
                        device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """[B, 2, n_range, n_doppler] coordinate channels (range in [0, 1), Doppler in [-1, 1))."""
    r = (torch.arange(n_range, device=device, dtype=dtype) + range_start) / n_range_total
    d = (torch.arange(n_doppler, device=device, dtype=dtype) - n_doppler // 2) / (n_doppler / 2)
    grid = torch.stack(torch.broadcast_tensors(r[:, None], d[None, :]))
    return grid.expand(batch, 2, n_range, n_doppler)


def _wrap_doppler(x: torch.Tensor, p: int) -> torch.Tensor:
    """Pad [B, C, R, D] circularly by ``p`` along Doppler (range is zero-padded by the convolution)."""
    if p == 0:
        return x
    return torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)


class _Conv(nn.Module):
    """k x k convolution with the RD padding (circular Doppler, zero range), batch norm, leaky ReLU."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, stride: int = 1, norm: bool = True) -> None:
        super().__init__()
        self.pad = (k - 1) // 2 if stride == 1 else (k - stride) // 2
        self.conv = nn.Conv2d(c_in, c_out, k, stride=stride, padding=(self.pad, 0), bias=not norm)
        self.norm: nn.Module = nn.BatchNorm2d(c_out) if norm else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.norm(self.conv(_wrap_doppler(x, self.pad)))
        # in place when no graph is recorded (inference): y is this layer's own fresh output
        return F.leaky_relu(y, 0.1, inplace=not torch.is_grad_enabled())


class _Block(nn.Sequential):
    """Two 3 x 3 convolutions."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__(_Conv(c_in, c_out), _Conv(c_out, c_out))


class UNetGenerator(nn.Module):
    """U-Net that marks the RD cells holding real targets.

    Args:
        in_channels: feature channels F of the input (:class:`mmemp.data.FeatureSet`).
        base_channels: channels of the first level; level l has ``base * 2**l``.
        depth: number of 2 x 2 poolings (R and D must be divisible by ``2**depth``).
        coords: append the two coordinate channels.
        doppler_coord: include the Doppler coordinate (False: range only; for training with
            Doppler-roll augmentation, which makes the Doppler position meaningless).
        n_range: range bins of the full map (for the range coordinate of crops).

    ``forward(x [B, F, R, D], range_start=0) -> logits [B, R, D]``; ``sigmoid(logits)`` is the
    probability that a cell holds a real target.
    """

    def __init__(self, in_channels: int, base_channels: int = 16, depth: int = 3, coords: bool = True,
                 n_range: int = 256, doppler_coord: bool = True) -> None:
        super().__init__()
        if depth < 1 or base_channels < 1:
            raise ValueError("depth and base_channels must be positive")
        self.in_channels, self.base_channels, self.depth = int(in_channels), int(base_channels), int(depth)
        self.coords, self.n_range, self.doppler_coord = bool(coords), int(n_range), bool(doppler_coord)
        widths = [base_channels * 2**level for level in range(depth + 1)]
        c = in_channels + (self.n_coords if coords else 0)
        self.down = nn.ModuleList()
        for w in widths:
            self.down.append(_Block(c, w))
            c = w
        self.up_conv = nn.ModuleList()
        self.up_block = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.up_conv.append(_Conv(c, w, k=1))
            self.up_block.append(_Block(2 * w, w))
            c = w
        self.head = nn.Conv2d(c, 1, 1)

    def forward(self, x: torch.Tensor, range_start: int = 0) -> torch.Tensor:
        b, _, n_r, n_d = x.shape
        step = 2**self.depth
        if n_r % step or n_d % step:
            raise ValueError(f"range and Doppler sizes must be multiples of {step}, got {n_r} x {n_d}")
        if self.coords:
            grid = coordinate_channels(b, n_r, n_d, range_start, self.n_range, x.device, x.dtype)
            x = torch.cat([x, grid[:, :self.n_coords]], 1)
        skips = []
        for level, block in enumerate(self.down):
            x = block(x)
            if level < self.depth:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for conv, block, skip in zip(self.up_conv, self.up_block, reversed(skips)):
            # channels are reduced before upsampling: a 1 x 1 convolution at the coarse level costs a
            # 36th of a 3 x 3 one at the fine level, and the block after it mixes neighbours anyway
            x = F.interpolate(conv(x), scale_factor=2, mode="nearest")
            x = block(torch.cat([x, skip], 1))
        return self.head(x)[:, 0]

    def hyperparameters(self) -> dict[str, int | bool]:
        """The constructor arguments (saved with a checkpoint)."""
        return {"in_channels": self.in_channels, "base_channels": self.base_channels, "depth": self.depth,
                "coords": self.coords, "n_range": self.n_range, "doppler_coord": self.doppler_coord}

    @property
    def n_coords(self) -> int:
        """Coordinate channels appended (range, and Doppler unless ``doppler_coord`` is off)."""
        return 2 if self.doppler_coord else 1

    def fused(self) -> UNetGenerator:
        """An inference copy with every batch norm folded into its convolution (eval mode only)."""
        from torch.nn.utils.fusion import fuse_conv_bn_eval

        net = copy.deepcopy(self).eval()
        for m in net.modules():
            if isinstance(m, _Conv) and isinstance(m.norm, nn.BatchNorm2d):
                m.conv = fuse_conv_bn_eval(m.conv, m.norm)
                m.norm = nn.Identity()
        return net


class Discriminator(nn.Module):
    """PatchGAN critic of (features, label map) pairs.

    Args:
        in_channels: feature channels F.
        base_channels: channels of the first strided convolution (doubling, at most 8x).
        n_layers: strided 4 x 4 convolutions (each halves R and D).
        coords: append the two coordinate channels.
        n_range: range bins of the full map.

    ``forward(x [B, F, R, D], label [B, R, D] in [0, 1], range_start=0) -> logits
    [B, R / 2**n_layers, D / 2**n_layers]``: per patch, the belief that the label map is a real
    one rather than the generator's. Spectral normalisation keeps the critic Lipschitz, which
    keeps the adversarial term from swamping the focal loss.
    """

    def __init__(self, in_channels: int, base_channels: int = 16, n_layers: int = 4, coords: bool = True,
                 n_range: int = 256) -> None:
        super().__init__()
        from torch.nn.utils.parametrizations import spectral_norm

        self.coords, self.n_range = bool(coords), int(n_range)
        c = in_channels + 1 + (2 if coords else 0)
        layers: list[nn.Module] = []
        for k in range(n_layers):
            w = base_channels * min(2**k, 8)
            conv = _Conv(c, w, k=4, stride=2, norm=False)
            conv.conv = spectral_norm(conv.conv)
            layers.append(conv)
            c = w
        self.body = nn.Sequential(*layers)
        self.head = spectral_norm(nn.Conv2d(c, 1, 1))

    def forward(self, x: torch.Tensor, label: torch.Tensor, range_start: int = 0) -> torch.Tensor:
        b, _, n_r, n_d = x.shape
        parts = [x, label[:, None].to(x.dtype)]
        if self.coords:
            parts.append(coordinate_channels(b, n_r, n_d, range_start, self.n_range, x.device, x.dtype))
        return self.head(self.body(torch.cat(parts, 1)))[:, 0]
