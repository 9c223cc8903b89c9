"""The original study's photoreal figure (its Fig. 4b-e) for one reconstruction, with its numbers.

Given the measured focal stack, a reconstructed light field and the ground-truth light field
of the same camera, :func:`photoreal_figure` draws

1. the first and the fifth (or last) plane of the stack, each divided by its detection weight;
2. the all-in-focus image (:func:`~focalstack.lightfield.products.all_in_focus`, ``"fusion"``)
   of the reconstruction and of the truth, each on the depth of its own
   :func:`~focalstack.lightfield.products.depth_map`;
3. enlarged crops of an occlusion region, chosen from the data (the window with the largest
   depth discontinuity in the truth's depth map, :func:`occlusion_window`) unless one is given,
   with the PSNR and SSIM of the reconstruction's crop against the truth's;
4. the left, central and right views at ``u = -B/2, 0, +B/2`` for the largest baseline ``B`` the
   open aperture allows (:func:`~focalstack.lightfield.products.max_stereo_baseline`), with the
   shift of the occluder between the left and the right view read from each depth map;
5. the stereo pair (left beside right) with its baseline in centimetres;

and returns the figure with a dict of the numbers (strict-JSON-able: an undefined value is
``None`` with the reason beside it). Everything is computed here from the arrays given.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy import ndimage

from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.lightfield import products
from focalstack.plotting import new_figure, srgb8
from focalstack.recon.metrics import psnr, ssim

#: The stack planes the original figure shows (counted from 1): the first and the fifth.
PLANES = (1, 5)
#: Percentile of the truth's all-in-focus luminance shown as white, and the top of the PSNR / SSIM data range.
WHITE_PERCENTILE = 99.5
#: Smallest side of the occlusion crop [pixels]: SSIM needs its 7 x 7 window several times over.
MIN_CROP = 16


def crop_size(resolution: Sequence[int]) -> int:
    """Default side of the occlusion crop: a quarter of the shorter image side, at least :data:`MIN_CROP`."""
    return int(min(min(resolution), max(MIN_CROP, min(resolution) // 4)))


def occlusion_window(depth: products.DepthMap, size: int) -> tuple[int, int]:
    """Top-left corner ``(y0, x0)`` of the ``size x size`` window with the largest depth discontinuity.

    The discontinuity is the gradient magnitude of the depth map's disparity (pixels per
    view step, 3 x 3 median-filtered against single-pixel outliers), weighted by the sweep's
    confidence (no depth edge is trusted where there is no texture), summed over the window;
    the first window of the largest sum wins. (Weighting by the least confidence within 2 px,
    tried to keep the window off an object's edge against a black background, moved the
    room's window from the box's occlusion onto the plain wall: not kept.)
    """
    disparity = np.asarray(depth.disparity if depth.disparity is not None else depth.shear, dtype=np.float64)
    ny, nx = disparity.shape
    size = int(min(size, ny, nx))
    smooth = ndimage.median_filter(disparity, size=3, mode="nearest")
    gy, gx = np.gradient(smooth)
    edge = np.hypot(gy, gx) * depth.confidence
    total = ndimage.uniform_filter(edge, size=size, mode="constant") * size * size
    # uniform_filter centres the box at (size - 1) // 2 ... size // 2: keep centres whose box lies inside.
    lo, hi = size // 2, size - 1 - size // 2
    inside = total[lo:ny - hi, lo:nx - hi]
    cy, cx = np.unravel_index(int(np.argmax(inside)), inside.shape)
    return int(cy), int(cx)


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else image @ products.LUMINANCE


def _occluder_shift(depth: products.DepthMap, occluder: np.ndarray, baseline: float, pixel_pitch: float) -> float:
    """Median shift ``x_right - x_left`` [px] of the occluder's pixels between the views ``B`` apart."""
    return float(np.median(depth.shear[occluder])) * baseline / pixel_pitch


def photoreal_numbers(stack: FocalStack, reconstruction: LightField, truth: LightField, *,
                      crop: tuple[int, int, int] | None = None, depths: int = 32,
                      label: str = "reconstruction") -> tuple[dict[str, Any], dict[str, Any]]:
    """The figure's numbers and its images: ``(numbers, images)``; see :func:`photoreal_figure`."""
    camera = truth.camera
    ny, nx = camera.resolution
    if reconstruction.camera.resolution != camera.resolution or reconstruction.camera.views != camera.views:
        raise FocalstackError("the photoreal figure needs the reconstruction on the truth's pixel and view grid")
    chosen = [min(k, camera.n_planes) for k in PLANES]
    planes = [stack.data[k - 1] / stack.camera.weights[k - 1] for k in chosen]
    maps = {name: products.depth_map(lf, depths=depths) for name, lf in (("rec", reconstruction), ("truth", truth))}
    fused = {name: products.all_in_focus(lf, method="fusion", depth=maps[name])
             for name, lf in (("rec", reconstruction), ("truth", truth))}
    if crop is None:
        size = crop_size((ny, nx))
        y0, x0 = occlusion_window(maps["truth"], size)
        how = "the window with the largest depth discontinuity in the truth's depth map"
    else:
        x0, y0, size = (int(c) for c in crop)
        if not (size >= 7 and 0 <= x0 and 0 <= y0 and x0 + size <= nx and y0 + size <= ny):
            raise FocalstackError(f"the photoreal crop x={x0}, y={y0}, size {size} must be at least 7 px and lie "
                                  f"inside the {nx} x {ny} px field of view")
        how = "given"
    window = (slice(y0, y0 + size), slice(x0, x0 + size))
    crops = {name: image[window] for name, image in fused.items()}
    true_grey = _grey(fused["truth"])
    # The display white, not the peak: a specular highlight ten times the scene's level would lift every PSNR by 20 dB.
    data_range = float(np.percentile(true_grey, WHITE_PERCENTILE) - true_grey.min()) or 1.0
    quality: dict[str, Any] = {}
    for key, (a, b) in {"crop_quality": (crops["truth"], crops["rec"]),
                          "all_in_focus_quality": (fused["truth"], fused["rec"])}.items():
        value = psnr(_grey(a), _grey(b), data_range=data_range)
        quality[key] = {"psnr_db": value if math.isfinite(value) else None,
                        "ssim": ssim(_grey(a), _grey(b), data_range=data_range)}
        if not math.isfinite(value):
            quality[key]["undefined"] = "identical images: the PSNR is infinite"

    baseline = products.max_stereo_baseline(camera)
    disparity: dict[str, Any] = {"baseline_m": baseline, "baseline_cm": baseline * 100}
    views: list[np.ndarray] = []  # the reconstruction's, shown; the truth's shift comes from its depth map
    if baseline > 0:
        views = [products.view(reconstruction, u, 0.0) for u in (-baseline / 2, 0.0, baseline / 2)]
        # The occluder: the crop's pixels nearer than the middle of its disparity span, by the truth's depth.
        true_d = maps["truth"].disparity[window]
        low, high = np.percentile(true_d, [10, 90])
        occluder = np.zeros((ny, nx), dtype=bool)
        occluder[window] = true_d > (low + high) / 2 if high > low else True
        rec_shift = _occluder_shift(maps["rec"], occluder, baseline, camera.pixel_pitch)
        true_shift = _occluder_shift(maps["truth"], occluder, baseline, camera.pixel_pitch)
        disparity.update({"u_m": [-baseline / 2, 0.0, baseline / 2], "occluder_pixels": int(occluder.sum()),
                          "reconstruction_px": rec_shift, "truth_px": true_shift,
                          "difference_px": rec_shift - true_shift,
                          "occluder_depth_m": float(np.median(maps["truth"].depth[occluder])),
                          "definition": "median over the occluder's pixels (the crop's nearer half by the truth's "
                                        "disparity) of each depth map's shear b times B / dx: the shift "
                                        "x_right - x_left [px] between the views at u = +B/2 and -B/2"})
    else:
        disparity["undefined"] = "no two open views at v = 0: no stereo baseline"
    numbers = {"label": label, "planes": [{"plane": k, "focus_distance_m": float(camera.focus_distances[k - 1]),
                                           "weight": float(stack.camera.weights[k - 1])} for k in chosen],
               "crop": {"x": x0, "y": y0, "size": size, "chosen": how},
               "data_range": data_range,
               "data_range_note": f"PSNR and SSIM on luminance, data range the truth's all-in-focus "
                                  f"{WHITE_PERCENTILE:g}th percentile (its display white) - min "
                                  "over the whole field of view",
               **quality, "stereo": disparity, "depth_sweep": int(depths)}
    images = {"planes": planes, "fused": fused, "crops": crops, "views": views, "depth": maps}
    return numbers, images


def _show(ax, image: np.ndarray, white: float, title: str) -> None:
    encoded = srgb8(np.clip(image, 0, None), white)
    ax.imshow(encoded, cmap="gray" if encoded.ndim == 2 else None, vmin=0, vmax=255, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=8)


def _box(ax, crop: dict[str, Any], colour: str = "yellow") -> None:
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((crop["x"] - 0.5, crop["y"] - 0.5), crop["size"], crop["size"], fill=False,
                           edgecolor=colour, lw=1.0))


def _number(value: float | None, fmt: str) -> str:
    return "n/a" if value is None else format(value, fmt)


def photoreal_figure(stack: FocalStack, reconstruction: LightField, truth: LightField, *,
                     crop: tuple[int, int, int] | None = None, depths: int = 32,
                     label: str = "reconstruction"):
    """The original study's Fig. 4b-e for ``reconstruction``: returns ``(figure, numbers)``.

    ``crop`` is ``(x0, y0, size)`` in pixels of the field of view (default:
    :func:`occlusion_window` on the truth's depth map, side :func:`crop_size`); ``depths``
    the plane-sweep count of both depth maps. The numbers: the planes shown, the crop and how
    it was chosen, PSNR [dB] and SSIM of the crop and of the whole all-in-focus image against
    the truth's (luminance, ``data_range`` the truth's :data:`WHITE_PERCENTILE` th percentile
    minus its minimum), and under ``stereo`` the baseline and
    the occluder's shift between the left and the right view in each light field.
    """
    numbers, images = photoreal_numbers(stack, reconstruction, truth, crop=crop, depths=depths, label=label)
    fused, views = images["fused"], images["views"]
    white = float(np.percentile(_grey(fused["truth"]), WHITE_PERCENTILE)) or 1.0
    fig = new_figure(11.0, 11.5)
    grid = fig.add_gridspec(4, 4)
    for c, (plane, image) in enumerate(zip(numbers["planes"], images["planes"])):
        plane_white = float(np.percentile(_grey(image), WHITE_PERCENTILE)) or white
        _show(fig.add_subplot(grid[0, c]), image, plane_white,
              f"plane {plane['plane']} / w: focus {plane['focus_distance_m'] * 1e3:.0f} mm")
    for c, (name, title) in enumerate((("rec", f"all-in-focus: {label}"), ("truth", "all-in-focus: truth")), 2):
        ax = fig.add_subplot(grid[0, c])
        _show(ax, fused[name], white, title)
        _box(ax, numbers["crop"])
    crop, quality, stereo = numbers["crop"], numbers["crop_quality"], numbers["stereo"]
    for c, (name, title) in enumerate((("rec", f"{label} crop\nPSNR {_number(quality['psnr_db'], '.2f')} dB, "
                                               f"SSIM {quality['ssim']:.3f}"),
                                       ("truth", f"truth crop\n{crop['size']} px at x {crop['x']}, y {crop['y']}"))):
        _show(fig.add_subplot(grid[1, c]), images["crops"][name], white, title)
    span = [np.nanpercentile(images["depth"][n].disparity, [1, 99]) for n in ("rec", "truth")]
    lo, hi = float(min(s[0] for s in span)), float(max(s[1] for s in span))
    for c, name in enumerate(("rec", "truth"), 2):
        ax = fig.add_subplot(grid[1, c])
        shown = ax.imshow(images["depth"][name].disparity, cmap="viridis", vmin=lo, vmax=hi if hi > lo else lo + 1,
                          interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"depth map of {label if name == 'rec' else 'truth'}\ndisparity [px per view step]", fontsize=8)
        _box(ax, crop, "white")
        if c == 3:  # beside its panel (a layout-managed bar would sit at the figure's edge)
            fig.colorbar(shown, cax=ax.inset_axes((1.03, 0.1, 0.05, 0.8)))
    if views:
        b_cm = stereo["baseline_cm"]
        for c, (u, title) in enumerate(zip(stereo["u_m"], ("left", "central", "right"))):
            ax = fig.add_subplot(grid[2, c])
            _show(ax, views[c], white, f"{title} view of {label}\nu = {u * 1e3:+.2f} mm")
            _box(ax, crop)
        ax = fig.add_subplot(grid[2, 3])
        ax.set_axis_off()
        ax.text(0.0, 0.95, "\n".join([
            f"baseline B = {b_cm:.3g} cm (largest the aperture allows)",
            f"occluder at {stereo['occluder_depth_m'] * 1e3:.0f} mm ({stereo['occluder_pixels']} px of the crop)",
            "shift x_right - x_left of the occluder:",
            f"  {label}: {stereo['reconstruction_px']:+.2f} px",
            f"  truth: {stereo['truth_px']:+.2f} px",
            f"  difference: {stereo['difference_px']:+.2f} px",
            f"all-in-focus PSNR {_number(numbers['all_in_focus_quality']['psnr_db'], '.2f')} dB, "
            f"SSIM {numbers['all_in_focus_quality']['ssim']:.3f}"]), fontsize=8, va="top", family="monospace",
            transform=ax.transAxes)
        ax = fig.add_subplot(grid[3, :])
        _show(ax, products.side_by_side(views[0], views[2]), white,
              f"stereo pair of {label} (left | right, parallel viewing), baseline {b_cm:.3g} cm")
    return fig, numbers


def photoreal_lines(numbers: dict[str, Any], *, image: str = "photoreal.png", heading: str = "## Photoreal figure",
                    chosen: str = "the lowest max RE") -> list[str]:
    """A report's markdown section on the photoreal figure (the original study's Fig. 4b-e) and its numbers.

    ``numbers`` as :func:`photoreal_figure` returns them; ``image`` the figure's path relative to the
    report, ``chosen`` why this reconstruction is shown.
    """
    crop, quality, whole, stereo = (numbers["crop"], numbers["crop_quality"], numbers["all_in_focus_quality"],
                                    numbers["stereo"])
    planes = " and ".join(f"{p['plane']} ({p['focus_distance_m'] * 1e3:.0f} mm)" for p in numbers["planes"])
    lines = [heading, "",
             f"As the original study's Fig. 4b-e, for **{numbers['label']}** ({chosen}): planes {planes} of "
             "the stack divided by their weights; the all-in-focus image (fusion on each light field's own depth "
             f"map) of the reconstruction and of the truth; their {crop['size']} px crops at x {crop['x']}, "
             f"y {crop['y']} ({crop['chosen']}); the depth maps; the left, central and right views; the stereo pair.",
             "", "| | PSNR [dB] | SSIM |", "|---|---:|---:|",
             f"| occlusion crop | {_number(quality['psnr_db'], '.2f')} | {quality['ssim']:.4f} |",
             f"| whole all-in-focus image | {_number(whole['psnr_db'], '.2f')} | {whole['ssim']:.4f} |", "",
             f"({numbers['data_range_note']}: {numbers['data_range']:.4g}.)", ""]
    if "reconstruction_px" in stereo:
        lines += [f"Stereo baseline {stereo['baseline_cm']:.3g} cm (the largest the aperture allows). Shift of the "
                  f"occluder ({stereo['occluder_depth_m'] * 1e3:.0f} mm) from the left to the right view: "
                  f"{stereo['reconstruction_px']:+.2f} px in the reconstruction, {stereo['truth_px']:+.2f} px in the "
                  f"truth (difference {stereo['difference_px']:+.2f} px; {stereo['definition']}).", ""]
    else:
        lines += [f"No stereo pair: {stereo['undefined']}.", ""]
    return lines + [f"![photoreal figure]({image})", ""]
