"""Seeded procedural textures, one family per material class.

Every texture is a square uint8 sRGB image [S, S, 3] that tiles seamlessly (all patterns
wrap around the edges), because the renderer repeats it every ``tile_m`` metres over a
surface (see :data:`TILE_M`). Patterns are built from parts at least a few centimetres
across, so that at driving distances they stay larger than a pixel: corner detectors
(Shi-Tomasi, FAST) find them and pyramidal Lucas-Kanade can track them without the texture
aliasing into flicker.

Randomness comes only from the ``np.random.Generator`` passed in: the same generator
state gives the same array.
"""

from __future__ import annotations

from enum import Enum

import numpy as np


class MaterialClass(Enum):
    """Visual material families; each has a texture generator and a default tile size."""

    ROAD = "road"
    FACADE = "facade"
    VEHICLE = "vehicle"
    PERSON = "person"
    GENERIC = "generic"


#: Metres of surface covered by one repeat of each class's texture (keeps texel density
#: similar across objects: 256 px per tile is 0.4 - 1.6 cm per texel).
TILE_M: dict[MaterialClass, float] = {
    MaterialClass.ROAD: 4.0,
    MaterialClass.FACADE: 4.0,
    MaterialClass.VEHICLE: 2.0,
    MaterialClass.PERSON: 1.0,
    MaterialClass.GENERIC: 2.0,
}


# --- building blocks (float images in [0, 1], all periodic) ---------------------------------


def value_noise(rng: np.random.Generator, size_px: int, cells: int, octaves: int = 3,
                persistence: float = 0.5) -> np.ndarray:
    """Periodic fractal value noise [S, S] in [0, 1].

    Args:
        size_px: side S of the image.
        cells: lattice cells across the image for the first octave (feature size S / cells).
        octaves: number of octaves; each doubles the lattice frequency.
        persistence: amplitude factor per octave.
    """
    out = np.zeros((size_px, size_px))
    amp, total = 1.0, 0.0
    for k in range(octaves):
        c = cells * 2**k
        g = rng.random((c, c))
        x = np.arange(size_px) * (c / size_px)
        i0 = np.floor(x).astype(int) % c
        i1 = (i0 + 1) % c
        f = x - np.floor(x)
        f = f * f * (3.0 - 2.0 * f)  # smoothstep: continuous gradient across lattice cells
        rows0, rows1 = g[i0], g[i1]  # [S, c]
        top = rows0[:, i0] * (1 - f) + rows0[:, i1] * f
        bot = rows1[:, i0] * (1 - f) + rows1[:, i1] * f
        out += amp * (top * (1 - f)[:, None] + bot * f[:, None])
        total += amp
        amp *= persistence
    return out / total


def checker(size_px: int, squares: int) -> np.ndarray:
    """Checkerboard [S, S] of 0 and 1 with ``squares`` (even) squares per side."""
    idx = (np.arange(size_px) * squares) // size_px
    return ((idx[:, None] + idx[None, :]) % 2).astype(float)


def _fill_rect(img: np.ndarray, y0: int, x0: int, h: int, w: int, color) -> None:
    """Paint an axis-aligned rectangle into ``img`` [S, S, C] in place, wrapping at the edges."""
    s = img.shape[0]
    rows = (y0 + np.arange(max(h, 1))) % s
    cols = (x0 + np.arange(max(w, 1))) % s
    img[np.ix_(rows, cols)] = color


def _disk_mask(size_px: int, cy: float, cx: float, r: float) -> np.ndarray:
    """Boolean [S, S] disk of radius ``r`` px at (cy, cx), measured on the torus (wraps)."""
    a = np.arange(size_px)
    dy = np.abs(a - cy)
    dy = np.minimum(dy, size_px - dy)
    dx = np.abs(a - cx)
    dx = np.minimum(dx, size_px - dx)
    return dy[:, None] ** 2 + dx[None, :] ** 2 <= r * r


def random_rectangles(img: np.ndarray, rng: np.random.Generator, count: int, min_px: int, max_px: int,
                      palette: np.ndarray) -> None:
    """Paint ``count`` random rectangles (sides in [min_px, max_px]) from ``palette`` [P, 3] in place."""
    s = img.shape[0]
    for _ in range(count):
        h, w = rng.integers(min_px, max_px + 1, size=2)
        y0, x0 = rng.integers(0, s, size=2)
        _fill_rect(img, int(y0), int(x0), int(h), int(w), palette[rng.integers(len(palette))])


def random_blobs(img: np.ndarray, rng: np.random.Generator, count: int, min_r: float, max_r: float,
                 palette: np.ndarray) -> None:
    """Paint ``count`` random disks (radii in [min_r, max_r] px) from ``palette`` [P, 3] in place."""
    s = img.shape[0]
    for _ in range(count):
        m = _disk_mask(s, rng.uniform(0, s), rng.uniform(0, s), rng.uniform(min_r, max_r))
        img[m] = palette[rng.integers(len(palette))]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def _shade(img: np.ndarray, noise: np.ndarray, amount: float) -> np.ndarray:
    """Multiply colours [S, S, 3] by 1 + amount * (noise - 0.5)."""
    return img * (1.0 + amount * (noise - 0.5))[..., None]


# --- material classes -----------------------------------------------------------------------


def road_texture(rng: np.random.Generator, size_px: int = 256, lane_marking: bool = True) -> np.ndarray:
    """Asphalt with speckle, patches and stains, and one dashed lane marking along the u axis.

    With the default 4 m tile the marking is 0.15 m wide and 2 m long, repeating every 4 m
    along u (the object's local x for a ground plane) and every 4 m across it.
    """
    s = size_px
    img = np.full((s, s, 3), 0.30)
    img = _shade(img, value_noise(rng, s, 8, octaves=3), 0.5)
    patches = np.array([[0.22, 0.22, 0.23], [0.36, 0.35, 0.34], [0.18, 0.18, 0.19], [0.42, 0.41, 0.40]])
    random_rectangles(img, rng, 14, s // 24, s // 6, patches)  # repairs, manhole-like patches
    random_blobs(img, rng, 10, s / 96, s / 32, np.array([[0.12, 0.12, 0.13], [0.50, 0.49, 0.47]]))
    speckle = rng.random((s, s)) < 0.02
    img[speckle] *= rng.uniform(0.6, 1.6, size=(int(speckle.sum()), 1))
    if lane_marking:
        w, length = max(2, round(s * 0.15 / 4.0)), round(s * 0.5)
        _fill_rect(img, s // 2 - w // 2, s // 4, w, length, np.array([0.85, 0.85, 0.82]))
    return _to_uint8(img)


def facade_texture(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Plaster or brick wall with a 2 x 2 grid of framed, divided windows per tile (4 m default)."""
    s = size_px
    base = rng.choice(np.array([[0.75, 0.68, 0.55], [0.62, 0.35, 0.28], [0.80, 0.80, 0.76], [0.55, 0.57, 0.60]]))
    img = np.tile(base, (s, s, 1)).astype(float)
    img = _shade(img, value_noise(rng, s, 6, octaves=3), 0.35)
    course = max(2, s // 32)  # brick courses: a darker mortar line every ~12 cm
    img[::course] *= 0.8
    frame = np.array([0.92, 0.92, 0.90])
    half = s // 2
    for iy in range(2):
        for ix in range(2):
            wy, wx = round(0.35 * half), round(0.30 * half)
            y0 = iy * half + round(0.30 * half)
            x0 = ix * half + round(0.20 * half)
            glass = np.array([0.10, 0.14, 0.20]) + rng.uniform(0.0, 0.25) * np.array([0.5, 0.6, 0.7])
            t = max(2, s // 64)
            _fill_rect(img, y0 - t, x0 - t, wy + 2 * t, wx + 2 * t, frame)
            _fill_rect(img, y0, x0, wy, wx, glass)
            _fill_rect(img, y0 + wy // 2 - t // 2, x0, t, wx, frame)  # transom
            _fill_rect(img, y0, x0 + wx // 2 - t // 2, wy, t, frame)  # mullion
            if rng.random() < 0.5:  # a lit pane or a curtain
                _fill_rect(img, y0, x0, wy // 2 - t // 2, wx // 2 - t // 2, np.array([0.85, 0.75, 0.45]))
            _fill_rect(img, y0 + wy + t, x0 - 2 * t, 2 * t, wx + 4 * t, frame * 0.8)  # sill
    random_rectangles(img, rng, 6, s // 40, s // 14, np.array([[0.3, 0.3, 0.3], [0.9, 0.9, 0.85]]))  # signs
    return _to_uint8(img)


def vehicle_texture(rng: np.random.Generator, size_px: int = 256, base_rgb=None) -> np.ndarray:
    """Painted body panels with seams, stickers and dirt; 2 m tile by default.

    Args:
        base_rgb: paint colour in [0, 1] sRGB, or None for a random saturated colour.
    """
    s = size_px
    if base_rgb is None:
        hue = rng.uniform(0, 1)
        base = np.clip(np.abs(((hue * 6 + np.array([0.0, 4.0, 2.0])) % 6) - 3) - 1, 0, 1) * 0.7 + 0.1
    else:
        base = np.asarray(base_rgb, dtype=float)
    img = np.tile(base, (s, s, 1)).astype(float)
    img = _shade(img, value_noise(rng, s, 4, octaves=2), 0.25)
    seam = max(2, s // 96)
    for k in range(rng.integers(2, 4)):  # panel seams, unevenly spaced
        p = int(rng.integers(0, s))
        if k % 2:
            img[:, p:p + seam] *= 0.35
        else:
            img[p:p + seam] *= 0.35
    dark = np.array([[0.08, 0.08, 0.10], [0.15, 0.16, 0.18]])
    random_rectangles(img, rng, 5, s // 12, s // 5, dark)  # windows, grilles, handles
    light = np.array([[0.95, 0.95, 0.92], [0.95, 0.80, 0.20], [0.85, 0.15, 0.10], [0.2, 0.4, 0.9]])
    random_rectangles(img, rng, 10, s // 40, s // 12, light)  # stickers, lights, plates
    random_blobs(img, rng, 6, s / 80, s / 30, np.array([[0.35, 0.30, 0.25]]))  # mud
    return _to_uint8(img)


def clothing_texture(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Plaid or stripes in random colours with prints; 1 m tile by default."""
    s = size_px
    cols = rng.uniform(0.1, 0.9, size=(3, 3))
    period = int(rng.choice([s // 8, s // 6, s // 4]))
    a = (np.arange(s) % period) < period // 2
    if rng.random() < 0.5:
        img = np.where((a[:, None] ^ a[None, :])[..., None], cols[0], cols[1]).astype(float)
    else:
        img = np.where(a[:, None, None], cols[0], cols[1]) * np.ones((1, s, 1))
    img = _shade(img, value_noise(rng, s, 8, octaves=2), 0.3)
    random_rectangles(img, rng, 6, s // 20, s // 8, cols)
    random_blobs(img, rng, 5, s / 60, s / 24, np.vstack([cols, [[0.95, 0.95, 0.95]]]))
    return _to_uint8(img)


def generic_texture(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Checkerboard, random rectangles and blobs and value noise: corners everywhere."""
    s = size_px
    palette = rng.uniform(0.05, 0.95, size=(6, 3))
    img = np.where(checker(s, 8)[..., None] > 0.5, palette[0], palette[1]).astype(float)
    random_rectangles(img, rng, 20, s // 24, s // 6, palette)
    random_blobs(img, rng, 10, s / 48, s / 16, palette)
    img = _shade(img, value_noise(rng, s, 8, octaves=3), 0.4)
    return _to_uint8(img)


_MAKERS = {
    MaterialClass.ROAD: road_texture,
    MaterialClass.FACADE: facade_texture,
    MaterialClass.VEHICLE: vehicle_texture,
    MaterialClass.PERSON: clothing_texture,
    MaterialClass.GENERIC: generic_texture,
}


def tint(texture: np.ndarray, rgb_linear) -> np.ndarray:
    """``texture`` uint8 sRGB [S, S, 3] recoloured to the colour ``rgb_linear`` [3] (linear RGB).

    The hue is the colour's; the mean albedo is the geometric mean of the colour's and the
    texture's own (display colours such as Sionna's are brighter than a facade or a road), and
    the pattern (linear luminance relative to its mean) is kept, so an object shown in its own
    colour still has the corners a feature tracker needs.
    """
    c = texture.astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    lum = lin.mean(axis=2)
    rgb = np.clip(np.asarray(rgb_linear, dtype=float), 0.0, 1.0)
    mean_tex, mean_rgb = max(float(lum.mean()), 1e-6), max(float(rgb.mean()), 1e-6)
    out = lum[..., None] / mean_tex * np.sqrt(mean_tex * mean_rgb) * rgb / mean_rgb
    out = np.clip(out, 0.0, 1.0)
    out = np.where(out <= 0.0031308, 12.92 * out, 1.055 * out ** (1 / 2.4) - 0.055)
    return _to_uint8(out)


def make_texture(material: MaterialClass | str, rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Texture [size_px, size_px, 3] uint8 (sRGB) for a material class; see :data:`TILE_M` for its tile size."""
    return _MAKERS[MaterialClass(material)](rng, size_px)
