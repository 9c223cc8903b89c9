r"""Light-field products: sub-aperture views, refocusing, stereo pairs, depth maps.

Everything works on a :class:`focalstack.files.LightField` ``L[v, u, y, x]`` (``[..., c]``
for colour) on the reference plane ``F_ref`` and returns images of the camera's
field of view (``n_y x n_x``, the margin removed), in the light field's radiance
units, as float64.

Geometry (``DESIGN.md`` sections 2 and 3): an object at image distance ``F_obj``
appears in view ``u`` at ``x_0 + b u`` with the shear ``b = F_ref/F_obj - 1``, so

- refocusing to a virtual plane ``F`` averages the views read at ``x + b u``
  (the refocus operator of :mod:`focalstack.recon.operators`, one plane, weight 1);
- the disparity between views ``u_1 < u_2`` is ``b (u_2 - u_1) / dx`` pixels, negative
  (leftwards) for objects nearer than the reference focus;
- a depth ``z`` and a shear are related through the thin lens,
  ``1/F = 1/f - 1/z`` (:func:`shear_of_depth`, :func:`depth_of_shear`);
- the disparity in the sense of the HCI benchmark is ``d = -b du/dx`` pixels per view step,
  positive for objects nearer than the reference focus (:func:`disparity_of_shear`,
  :func:`focalstack.files.disparity_of_depth`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
from scipy import ndimage

from focalstack import checks
from focalstack.camera import Camera, refocus_distance, shear_of_distance
from focalstack.errors import FocalstackError
from focalstack.files import LightField, write_image_exr, write_png
from focalstack.placement import image_distance, object_distance
from focalstack.provenance import provenance
from focalstack.recon.linop import apply_per_channel
from focalstack.recon.operators import refocus_operator

#: Linear-RGB (Rec. 709) luminance weights.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])

Progress = Callable[[Iterable], Iterable]


def luminance(data: np.ndarray, channels: int) -> np.ndarray:
    """Rec. 709 luminance of colour data (float64); single-channel data as they are."""
    data = np.asarray(data, dtype=np.float64)
    return data @ LUMINANCE if channels > 1 else data


def _is_colour(lightfield: LightField) -> bool:
    return lightfield.channels > 1


# ---------------------------------------------------------------------- depth <-> shear
def shear_of_depth(camera: Camera, depth: float | np.ndarray) -> np.ndarray:
    """Shear ``b = F_ref / F - 1`` of objects at ``depth`` [m] (``inf`` allowed)."""
    depth = np.asarray(depth, dtype=float)
    if np.any(~(depth > camera.focal_length)):
        raise FocalstackError(f"object distances must lie beyond the focal length {camera.focal_length} m, "
                              f"got {np.atleast_1d(depth).min():.6g} m")
    return shear_of_distance(camera.reference_distance, image_distance(camera.focal_length, depth))


def depth_of_shear(camera: Camera, shear: float | np.ndarray) -> np.ndarray:
    """Object distance [m] of a shear: ``F = F_ref / (1 + b)``, ``z = 1 / (1/f - 1/F)``; ``inf`` at or beyond ``F = f``."""
    shear = np.asarray(shear, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = camera.reference_distance / (1.0 + shear)
        z = object_distance(camera.focal_length, distance)
    return np.where((distance > camera.focal_length) & np.isfinite(z), z, np.inf)


def disparity_of_shear(camera: Camera, shear: float | np.ndarray) -> np.ndarray:
    """HCI disparity ``d = -b du / dx`` [px per view step] of a shear ``b`` (:func:`focalstack.files.disparity_of_depth`)."""
    return -np.asarray(shear, dtype=float) * camera.du / camera.pixel_pitch


# ---------------------------------------------------------------------- views
def _axis_weights(position: float, pitch: float, count: int, name: str) -> list[tuple[int, float]]:
    """Grid indices and linear weights of a coordinate [m] on ``count`` cells of ``pitch``."""
    index = position / pitch + (count - 1) / 2
    if not -1e-9 <= index <= count - 1 + 1e-9:  # before rounding: an index of 1e308 has no integer
        half = pitch * (count - 1) / 2
        raise FocalstackError(f"{name} = {position * 1e3:.4g} mm lies outside the view grid "
                              f"(-{half * 1e3:.4f} to {half * 1e3:.4f} mm)")
    nearest = round(index)
    if abs(index - nearest) < 1e-9:  # on a grid view: copy it exactly
        index = float(nearest)
    low = min(int(math.floor(index)), count - 1)
    t = index - low
    return [(low, 1.0 - t)] + ([(low + 1, t)] if t > 0 else [])


def view_weights(camera: Camera, u: float, v: float) -> list[tuple[int, int, float]]:
    """Bilinear weights ``(q, p, w)`` of the view at aperture point ``(u, v)`` [m].

    Exact at a grid view (one weight 1). Every cell with a non-zero weight must be
    open: views are interpolated between open cells, never extrapolated.
    """
    rows = _axis_weights(float(v), camera.du, camera.views[0], "v")
    cols = _axis_weights(float(u), camera.du, camera.views[1], "u")
    weights = [(q, p, wq * wp) for q, wq in rows for p, wp in cols if wq * wp > 0]
    closed = [(q, p) for q, p, _ in weights if not camera.open_cells[q, p]]
    if closed:
        q, p = closed[0]
        raise FocalstackError(
            f"the view at u = {u * 1e3:.4f} mm, v = {v * 1e3:.4f} mm needs the closed aperture cell "
            f"(row {q}, column {p}); views are interpolated between open cells only")
    return weights


def view(lightfield: LightField, u: float, v: float) -> np.ndarray:
    r"""The sub-aperture view at aperture point ``(u, v)`` [m], bilinear between grid views.

    .. math:: V(u, v) = \sum_{q,p} w_q(v)\, w_p(u)\, L[q, p]

    with linear weights on the four grid views around ``(u, v)``, all of them open
    (see :func:`view_weights`). At a grid view this is the view itself.
    """
    out = 0.0
    for q, p, w in view_weights(lightfield.camera, u, v):
        out = out + w * lightfield.interior()[q, p].astype(np.float64)
    return out


def grid_views(camera: Camera) -> list[tuple[int, int, float, float]]:
    """The open grid views as ``(q, p, u, v)`` with ``(u, v)`` in metres, row-major."""
    return [(int(q), int(p), float(camera.u_coords[p]), float(camera.v_coords[q]))
            for q, p in np.argwhere(camera.open_cells)]


# ---------------------------------------------------------------------- refocusing
def refocus(lightfield: LightField, *, image_distance: float | None = None,
            object_distance: float | None = None) -> np.ndarray:
    """The image of a virtual plane at an image distance ``F`` or focused on an object distance [m].

    Applies :func:`focalstack.recon.operators.refocus_operator` (weight 1, the exact box
    kernels of ``DESIGN.md`` section 3) on the light field's own margin: pixels
    within the plane's shear reach of the border of a margin-free light field see
    zeros outside the grid.
    """

    distance = refocus_distance(lightfield.camera, object_distance_m=object_distance, image_distance_m=image_distance)
    op = refocus_operator(lightfield.camera, distance, margin=lightfield.margin)
    forward = lambda lf: op.forward(lf)[0]  # noqa: E731
    if _is_colour(lightfield):
        return apply_per_channel(forward, lightfield.data)
    return forward(lightfield.data)


# ---------------------------------------------------------------------- stereo
def _stereo_rows(camera: Camera) -> list[int]:
    return [q for q, _ in _axis_weights(0.0, camera.du, camera.views[0], "v")]


def max_stereo_baseline(camera: Camera) -> float:
    """Largest baseline [m] whose views at ``u = -B/2, +B/2`` (``v = 0``) lie within the open cells.

    Zero when no such pair exists (a single view column, or no open cell at ``v = 0``).
    """
    rows = _stereo_rows(camera)
    open_row = camera.open_cells[rows].all(axis=0)
    u = camera.u_coords
    # The open run must be contiguous around u = 0; the half-baseline is its shorter side.
    reach = []
    for side in (u >= 0, u <= 0):
        run = None
        for p in sorted(np.flatnonzero(side), key=lambda p: abs(u[p])):
            if not open_row[p]:
                break
            run = abs(u[p])
        if run is None:
            return 0.0
        reach.append(run)
    return 2 * min(reach)


def stereo_pair(lightfield: LightField, baseline: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right views for a stereo ``baseline`` [m]: ``u = -B/2`` and ``u = +B/2`` at ``v = 0``.

    An object at image distance ``F_obj`` has the disparity ``x_right - x_left =
    (F_ref/F_obj - 1) B / dx`` pixels, negative (crossed) for objects nearer than
    the reference focus, positive beyond it.

    Raises
    ------
    FocalstackError
        When the baseline is not positive or the two views do not fit into the
        open aperture (the message gives the largest baseline that does).
    """
    try:
        baseline = float(baseline)
    except (TypeError, ValueError):
        raise FocalstackError(f"the stereo baseline must be a number of metres, got {baseline!r}") from None
    if not (math.isfinite(baseline) and baseline > 0):
        raise FocalstackError(f"the stereo baseline must be positive, got {baseline} m")
    camera = lightfield.camera
    largest = max_stereo_baseline(camera)
    if baseline > largest * (1 + 1e-9):
        raise FocalstackError(
            f"a stereo baseline of {baseline * 1e3:.4f} mm does not fit the aperture: the open views at v = 0 "
            f"span at most {largest * 1e3:.4f} mm (aperture diameter {camera.aperture_diameter * 1e3:.4f} mm)")
    half = min(baseline, largest) / 2
    return view(lightfield, -half, 0.0), view(lightfield, half, 0.0)


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Left image beside the right one (parallel viewing), ``(H, 2W[, c])``."""
    return np.concatenate([left, right], axis=1)


def anaglyph(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Red-cyan anaglyph ``(H, W, 3)``: red from the left image, green and blue from the right.

    Grey images give a grey anaglyph; colour images keep their own red, green and
    blue channels (a colour anaglyph).
    """
    left, right = np.asarray(left, dtype=np.float64), np.asarray(right, dtype=np.float64)
    if left.shape != right.shape:
        raise FocalstackError(f"the stereo images differ in shape: {left.shape} and {right.shape}")
    if left.ndim == 2:
        return np.stack([left, right, right], axis=-1)
    return np.stack([left[..., 0], right[..., 1], right[..., 2]], axis=-1)


# ---------------------------------------------------------------------- depth
@dataclass(frozen=True)
class DepthMap:
    """Per-pixel depth from a plane sweep (field of view ``n_y x n_x``).

    Attributes
    ----------
    depth : ndarray
        Object distance [m] (``inf`` for the far end at infinity).
    confidence : ndarray
        In [0, 1): how far the cost curve's dip stands above the noise,
        :func:`depth_confidence`; near 0 where the scene has no texture.
    shear : ndarray
        ``b = F_ref/F - 1`` of the estimate (dimensionless).
    image_distance : ndarray
        ``F`` of the estimate [m].
    sweep_shears : ndarray
        The shears tried, ascending.
    sweep_depths : ndarray
        Their object distances [m].
    window : int
        Side of the cost aggregation window [pixels].
    disparity : ndarray
        HCI disparity of the estimate, ``-b du/dx`` [px per view step] (:func:`disparity_of_shear`).
    noise : float
        The cost's noise level that :func:`depth_confidence` measured (radiance units squared).
    """

    depth: np.ndarray
    confidence: np.ndarray
    shear: np.ndarray
    image_distance: np.ndarray
    sweep_shears: np.ndarray
    sweep_depths: np.ndarray
    window: int
    disparity: np.ndarray | None = None
    noise: float = 0.0


def sweep_shears(camera: Camera, depths: int | Sequence[float] = 32, *, near: float | None = None,
                 far: float | None = None) -> np.ndarray:
    """Shears of a plane sweep, ascending (near objects first).

    ``depths`` is a count, spread evenly in shear (that is, in ``1/z``) between
    ``near`` and ``far`` [m], which default to the camera's working range, else to
    the focus distances of its first and last planes; or it is a sequence of object
    distances [m].
    """
    if not checks.is_integer(depths):
        shears = np.sort(shear_of_depth(camera, np.asarray(depths, dtype=float).ravel()))
        if shears.size < 3:
            raise FocalstackError("a plane sweep needs at least 3 depths")
        return shears
    if depths < 3:
        raise FocalstackError(f"a plane sweep needs at least 3 depths, got {depths}")
    if near is None or far is None:
        if camera.working_range is not None:
            default = camera.working_range
        elif camera.n_planes > 1:
            default = (float(camera.focus_distances[-1]), float(camera.focus_distances[0]))
        else:
            raise FocalstackError("the light field's camera has no working range: give the near and far "
                                  "object distances of the sweep")
        near = default[0] if near is None else near
        far = default[1] if far is None else far
    if not far > near:
        raise FocalstackError(f"the sweep needs near < far, got {near} m and {far} m")
    b_near, b_far = shear_of_depth(camera, [near, far])
    return np.linspace(b_near, b_far, int(depths))


#: Cubic B-spline interpolation for reading views between pixels: unlike linear
#: interpolation or the cell box kernels, it hardly blurs at any shift, so a large
#: sweep shear is not favoured just because it smooths away texture.
_SPLINE = dict(order=3, mode="nearest")


def _spline_views(grey: np.ndarray, views: list) -> list[np.ndarray]:
    """Cubic spline coefficients of each open view (computed once per sweep)."""
    return [ndimage.spline_filter(grey[q, p], **_SPLINE) for q, p, _, _ in views]


def _sheared_view(coefficients: np.ndarray, shear: float, u: float, v: float, pixel_pitch: float) -> np.ndarray:
    """A view read at ``x + b u``, ``y + b v`` (spline coefficients in, image out; edge values outside)."""
    # ndimage.shift gives out[x] = in[x - s], so s = -b u / dx reads in[x + b u / dx].
    return ndimage.shift(coefficients, (-shear * v / pixel_pitch, -shear * u / pixel_pitch), prefilter=False,
                         **_SPLINE)


def _vertex(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Abscissa of the parabola through three points per pixel (``x``, ``y``: ``(3, ...)``), clipped to them."""
    x0, x1, x2 = x
    y0, y1, y2 = y
    num = (x1 - x0) ** 2 * (y1 - y2) - (x1 - x2) ** 2 * (y1 - y0)
    den = (x1 - x0) * (y1 - y2) - (x1 - x2) * (y1 - y0)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = x1 - 0.5 * num / den
    # A minimum needs an upward parabola: den < 0 for x0 < x1 < x2; otherwise keep the grid point.
    return np.where(den < 0, np.clip(vertex, x0, x2), x1)


#: The confidence is 1/2 where the cost curve's contrast is this many times the noise level.
CONFIDENCE_KAPPA = 4.0
#: Texture fainter than this fraction of the white level (rms) counts as none, whatever the noise:
#: a reconstruction's faint ringing on a black background is not a surface to find a depth on.
TEXTURE_FLOOR = 1e-3


def depth_confidence(cost: np.ndarray, *, white: float, kappa: float = CONFIDENCE_KAPPA,
                     texture_floor: float = TEXTURE_FLOOR) -> tuple[np.ndarray, float]:
    r"""Confidence of a plane sweep's minimum, from the cost curve's contrast against the noise.

    With the cost curve :math:`C_k(x)` of every pixel (``cost[k, y, x]``), its contrast is
    :math:`\Delta(x) = \bar C(x) - \min_k C_k(x)`: how much the views disagree away from
    the best depth beyond the disagreement at it. Texture makes it large (misaligned
    views differ by the texture); a flat or black region leaves only the noise's
    fluctuation over the sweep, a fraction of the noise variance. The noise level is
    read from the data, robustly: :math:`\sigma^2 = \operatorname{median}_x \min_k C_k(x)`,
    the variance across views that remains at the best depth (Lambertian scenes
    leave only the noise there), plus a floor of ``texture_floor`` times the ``white``
    level (squared) so that a noise-free black region counts as untextured. Then

    .. math:: c(x) = \frac{\Delta(x)}{\Delta(x) + \kappa\,(\sigma^2 + (\rho\,w)^2)},

    which is 1/2 where the contrast is ``kappa`` times the noise level, tends to 1 on
    strong texture and to 0 without texture. Returns the confidence and
    :math:`\sigma^2`. A black light field (``white`` 0) gets confidence 0.
    """
    cost = np.asarray(cost, dtype=np.float64)
    c_min = cost.min(axis=0)
    contrast = np.maximum(cost.mean(axis=0) - c_min, 0.0)
    noise = float(np.median(c_min)) if c_min.size else 0.0
    level = kappa * (max(noise, 0.0) + (texture_floor * float(white)) ** 2)
    if not level > 0:
        return np.zeros_like(contrast), noise
    return contrast / (contrast + level), noise


def depth_map(lightfield: LightField, *, depths: int | Sequence[float] = 32, near: float | None = None,
              far: float | None = None, window: int = 5, progress: Progress | None = None) -> DepthMap:
    r"""Metric depth per pixel by a plane sweep with a photo-consistency cost.

    For each shear ``b_k`` of :func:`sweep_shears`, every open view is read at
    ``x + b_k u`` (cubic-spline interpolation, see :func:`_sheared_view`) and the
    cost is the variance across views, averaged over a ``window x window`` box:

    .. math:: C_k(x) = \big\langle \operatorname{Var}_{u}\, L(x + b_k u, u) \big\rangle_{window}.

    At the object's own shear all views agree and ``C`` is smallest. The
    minimum over ``k`` is refined by a parabola through it and its neighbours, then
    converted to metres with the thin lens (:func:`depth_of_shear`). Colour
    light fields are swept on their luminance. The confidence is the cost curve's
    contrast against the noise (:func:`depth_confidence`, the white level being the
    99.5th percentile of the views' luminance): low where the scene has no texture.

    Parameters
    ----------
    lightfield : LightField
        At least two open views.
    depths, near, far
        The sweep, see :func:`sweep_shears`.
    window : int, default 5
        Odd side of the cost aggregation box [pixels].
    progress : callable, optional
        Wraps the iterable of sweep steps (e.g. ``tqdm``).
    """
    camera = lightfield.camera
    if camera.n_open < 2:
        raise FocalstackError("a depth map needs a light field with at least 2 open views")
    if not checks.is_integer(window) or window < 1 or window % 2 == 0:
        raise FocalstackError(f"the cost window must be an odd positive number of pixels, got {window!r}")
    shears = sweep_shears(camera, depths, near=near, far=far)
    grey = luminance(lightfield.data, lightfield.channels)
    views = grid_views(camera)
    coefficients = _spline_views(grey, views)
    cost = np.empty((shears.size, *grey.shape[2:]))
    steps = range(shears.size) if progress is None else progress(range(shears.size))
    for k in steps:
        total = np.zeros(grey.shape[2:])
        squares = np.zeros(grey.shape[2:])
        for (_, _, u, v), coeffs in zip(views, coefficients):
            sheared = _sheared_view(coeffs, shears[k], u, v, camera.pixel_pitch)
            total += sheared
            squares += sheared**2
        mean = total / len(views)
        variance = np.maximum(squares / len(views) - mean**2, 0.0)
        cost[k] = ndimage.uniform_filter(variance, size=window, mode="nearest")
    m = lightfield.margin
    if m:
        cost = cost[:, m:-m, m:-m]
    best = np.argmin(cost, axis=0)
    inner = np.clip(best, 1, shears.size - 2)
    idx = np.stack([inner - 1, inner, inner + 1])
    x = shears[idx]
    y = np.take_along_axis(cost, idx, axis=0)
    # At the ends of the sweep the parabola runs through the last three steps, its vertex kept inside them.
    shear = _vertex(x, y)
    seen = np.abs(grey[camera.open_cells])
    white = float(np.percentile(seen, 99.5)) or float(seen.max())
    confidence, noise = depth_confidence(cost, white=white)
    with np.errstate(divide="ignore"):
        distance = camera.reference_distance / (1.0 + shear)
    return DepthMap(depth_of_shear(camera, shear), np.clip(confidence, 0.0, 1.0), shear, distance, shears,
                    depth_of_shear(camera, shears), int(window), disparity_of_shear(camera, shear), noise)


# ---------------------------------------------------------------------- all in focus
FUSIONS = ("fusion", "central")


def all_in_focus(lightfield: LightField, *, method: str = "fusion", depth: DepthMap | None = None,
                 **sweep) -> np.ndarray:
    r"""An image sharp at every depth.

    ``"central"``: the view at ``u = v = 0`` (a pinhole of one cell, interpolated
    for an even view grid), sharp but with only ``1/n_open`` of the light.
    ``"fusion"``: every pixel refocused at its own depth,

    .. math:: I(x) = \frac{1}{n_{open}} \sum_{(q,p)\ open} L_{q,p}(x + b(x)\,u_p,\ y + b(x)\,v_q),

    with ``b(x)`` from ``depth`` (computed by :func:`depth_map` with ``sweep``
    options when not given) and cubic-spline sampling; it keeps the light of the whole
    aperture and so the signal-to-noise ratio of refocusing.
    """
    checks.choice("all-in-focus method", method, FUSIONS)
    if method == "central":
        return view(lightfield, 0.0, 0.0)
    if depth is None:
        depth = depth_map(lightfield, **sweep)
    camera, m = lightfield.camera, lightfield.margin
    ny, nx = camera.resolution
    rows, cols = np.meshgrid(np.arange(ny, dtype=float) + m, np.arange(nx, dtype=float) + m, indexing="ij")
    shift = depth.shear / camera.pixel_pitch
    data = lightfield.data.astype(np.float64)
    planes = [data] if not _is_colour(lightfield) else [data[..., c] for c in range(data.shape[-1])]
    fused = []
    views = grid_views(camera)
    for plane in planes:
        total = np.zeros((ny, nx))
        for (_, _, u, v), coefficients in zip(views, _spline_views(plane, views)):
            coords = np.stack([rows + shift * v, cols + shift * u])
            total += ndimage.map_coordinates(coefficients, coords, prefilter=False, **_SPLINE)
        fused.append(total / camera.n_open)
    return fused[0] if len(fused) == 1 else np.stack(fused, axis=-1)


# ---------------------------------------------------------------------- output
#: Header attribute of product images (refocused images, views, depth maps).
PRODUCT_ATTRIBUTE = "product"


def output_stem(path: str | os.PathLike) -> Path:
    """``OUT.png`` or ``OUT.exr`` -> ``OUT``: the stem every file of one product shares."""
    path = Path(path)
    return path.with_suffix("") if path.suffix.lower() in (".png", ".exr") else path


def write_product(stem: str | os.PathLike, image: np.ndarray, *, product: str, lightfield: LightField,
                  white: float | None = None, channels: tuple[str, ...] | None = None,
                  png: bool = True, **settings) -> list[Path]:
    """Write ``stem.exr`` (linear, with metadata) and ``stem.png`` (sRGB preview).

    The EXR header ``product`` records the product name, its ``settings``, the
    camera and the provenance (including the source light field's own).
    """
    stem = Path(stem)
    meta = {"format": "image", "product": product, "settings": settings, **lightfield.camera.to_metadata(),
            "provenance": provenance(product=product, source_provenance=lightfield.provenance)}
    # Appended, not with_suffix(): stems such as "view_u+0.5000mm" contain dots.
    written = [write_image_exr(stem.parent / f"{stem.name}.exr", image, PRODUCT_ATTRIBUTE, meta, channels=channels)]
    if png:
        written.append(write_png(stem.parent / f"{stem.name}.png", image, white=white))
    return written
