"""Procedural textures of the ``room`` scene: tileable reflectance tiles and the check of their tables.

NumPy only; :func:`texture_image` caches the tiles, which Mitsuba textures then copy.
"""

from __future__ import annotations

import functools
from typing import Any, Mapping

import numpy as np

from focalstack import checks
from focalstack.checks import check_keys
from focalstack.errors import FocalstackError

PATTERNS = ("checker", "stripes", "wood", "marble")


def texture_spec(where: str, t: Any) -> dict[str, Any]:
    check_keys(where, t, ("pattern", "colors", "size", "resolution", "seed"), ("pattern", "colors", "size"))
    colors = t["colors"]
    if not isinstance(colors, list) or len(colors) != 2:
        raise FocalstackError(f"{where}.colors must be two [r, g, b] reflectances, got {colors!r}")
    return {
        "pattern": checks.choice(f"{where}.pattern", t["pattern"], PATTERNS),
        "colors": tuple(checks.vector(f"{where}.colors[{k}]", c, 3, low=0.0, low_inclusive=True, high=1.0)
                        for k, c in enumerate(colors)),
        "size": checks.number(f"{where}.size", t["size"], low=0.0),
        "resolution": checks.integer(f"{where}.resolution", t.get("resolution", 512), minimum=8, maximum=8192),
        "seed": checks.integer(f"{where}.seed", t.get("seed", 0), minimum=0, maximum=2**32 - 1),
    }


def _periodic_noise(n: int, rng: np.random.Generator, beta: float, stretch: float = 1.0) -> np.ndarray:
    """Tileable ``n x n`` noise in ``[-1, 1]``: white noise with power ``~ |k|^-beta``.

    Filtering in the discrete Fourier domain makes the noise periodic, so the
    texture repeats without seams; ``stretch`` > 1 elongates features along rows.
    """
    k = np.fft.fftfreq(n, 1 / n)
    ky, kx = np.meshgrid(k / stretch, k, indexing="ij")
    k2 = ky**2 + kx**2
    k2[0, 0] = np.inf  # no mean
    amplitude = k2 ** (-beta / 4)
    field = np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * amplitude).real
    return field / np.abs(field).max()


@functools.lru_cache(maxsize=32)
def _texture_cached(pattern: str, colors: tuple[tuple[float, ...], ...], resolution: int, seed: int) -> np.ndarray:
    n = resolution
    t, s = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")  # rows, columns
    rng = np.random.default_rng(seed)
    if pattern == "checker":
        mix = (np.floor(2 * s) + np.floor(2 * t)) % 2
    elif pattern == "stripes":
        mix = np.floor(2 * s) % 2
    elif pattern == "wood":
        # growth rings along the columns, bent by smooth noise stretched along the grain
        grain = _periodic_noise(n, rng, beta=4.0, stretch=6.0)
        mix = (0.5 + 0.5 * np.sin(2 * np.pi * (6 * s + 0.8 * grain))) ** 3
        mix = np.clip(mix + 0.08 * _periodic_noise(n, rng, beta=1.5), 0, 1)
    else:  # marble: sine veins along the diagonal, displaced by fractal turbulence
        turbulence = _periodic_noise(n, rng, beta=3.5)
        mix = np.sqrt(0.5 + 0.5 * np.sin(2 * np.pi * (2 * (s + t) + 1.5 * turbulence)))
    c0, c1 = (np.array(c) for c in colors)
    image = (c0 + mix[..., None] * (c1 - c0)).astype(np.float32)
    image.setflags(write=False)  # shared by the cache
    return image


def texture_image(spec: Mapping[str, Any]) -> np.ndarray:
    """One tileable tile ``[row, column, rgb]`` of linear reflectance of a texture spec (cached).

    Patterns on the tile ``(s, t) in [0, 1)^2``: ``checker`` 2 x 2 squares,
    ``stripes`` one stripe pair along ``s``, ``wood`` ``sin^3`` rings with noise,
    ``marble`` diagonal veins displaced by turbulence of power ``~ |k|^-3.5``. The tile covers
    ``spec["size"]`` metres of surface (see :func:`object_mesh` for the mapping).
    """
    return _texture_cached(spec["pattern"], tuple(spec["colors"]), spec["resolution"], spec["seed"])
