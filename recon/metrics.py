r"""Reconstruction quality (``DESIGN.md`` section 5): refocusing error and view quality.

Refocusing error at object depth ``z_p`` (image distance ``F_p``):

.. math:: RE(p) = \frac{\| F_p L_{rec} - F_p L_{true} \|_2}{\| F_p L_{true} \|_2}

with ``F_p`` the one-plane refocus operator of :mod:`focalstack.recon.operators` on the
reference field of view (the interior of the light-field grid). PSNR and SSIM
compare sub-aperture views on the same field of view. Everything accumulates in
float64; the functions are pure and take options by keyword.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from typing import Any

import numpy as np

from focalstack.camera import Camera, check_same_camera
from focalstack.errors import FocalstackError
from focalstack.files import LightField
from focalstack.placement import image_distance
from focalstack.recon.operators import FocalStackOperator

#: Depths of the default refocusing sweep.
SWEEP_DEPTHS = 25


def sweep_depths(camera: Camera, *, count: int = SWEEP_DEPTHS) -> np.ndarray:
    """Object distances [m] of the default sweep: ``count`` evenly spaced across the working range.

    Without a working range the sweep spans the planes' focus distances. A far end
    at infinity is swept evenly in image distance instead (evenly in dioptres).
    """
    if camera.working_range is not None:
        near, far = camera.working_range
    else:
        focus = camera.focus_distances
        near, far = float(focus.min()), float(focus.max())
    if near == far:
        return np.array([near])
    if np.isinf(far):
        f = camera.focal_length
        return 1.0 / (1.0 / f - 1.0 / np.linspace(image_distance(f, near), f, count))
    return np.linspace(near, far, count)


@lru_cache(maxsize=8)
def _sweep_operator(camera: Camera, depths: tuple[float, ...], margin: int) -> FocalStackOperator:
    distances = image_distance(camera.focal_length, np.array(depths))
    return FocalStackOperator(camera, margin=margin, plane_distances=distances, weights=np.ones(len(depths)))


def refocusing_images(light_field: np.ndarray, camera: Camera, *, depths: np.ndarray,
                      margin: int = 0) -> np.ndarray:
    """``F_p L`` for every depth: ``(len(depths), n_y, n_x)`` (colour: trailing channel axis)."""
    op = _sweep_operator(camera, tuple(float(z) for z in np.atleast_1d(depths)), int(margin))
    lf = np.asarray(light_field, dtype=np.float64)
    if lf.ndim == len(op.shape_in) + 1:
        return np.stack([op.forward(lf[..., c]) for c in range(lf.shape[-1])], axis=-1)
    return op.forward(lf)


def refocusing_error(L_rec: np.ndarray, L_true: np.ndarray, camera: Camera, *, depths: np.ndarray | None = None,
                     margin: int = 0) -> dict[str, Any]:
    """Refocusing error over a depth sweep.

    Parameters
    ----------
    L_rec, L_true : ndarray
        Light fields ``[v, u, y, x]`` (optionally ``[..., c]``) on the same grid with
        ``margin`` pixels around the camera's field of view.
    camera : Camera
        Their camera.
    depths : array_like or None
        Object distances [m]; default :func:`sweep_depths`.
    margin : int
        Margin of both light fields [pixels].

    Returns
    -------
    dict
        ``depths`` [m], ``re`` (one value per depth), ``max_re`` and ``mean_re``.

    Notes
    -----
    The default sweep (:func:`sweep_depths`) is linear in object distance across the
    working range. Refocusing to its ends can shear further than the light field's
    margin covers (:func:`focalstack.recon.operators.required_margin` of the sweep against that of
    the planes: 49 against 44 px for the ``disks`` camera at 301 px, 11x11 views). The
    light field is zero outside its grid (``DESIGN.md`` section 3), so the outermost
    image pixels at those depths see zeros in both truth and reconstruction: they are
    scored, but on the part of the aperture the light field carries only.
    """
    L_rec, L_true = _pair(L_rec, L_true)
    depths = sweep_depths(camera) if depths is None else np.atleast_1d(np.asarray(depths, dtype=float))
    truth = refocusing_images(L_true, camera, depths=depths, margin=margin)
    diff = refocusing_images(L_rec - L_true, camera, depths=depths, margin=margin)
    return refocusing_error_of_images(depths, diff, truth)


def refocusing_score(L_true: np.ndarray, camera: Camera, *, depths: np.ndarray | None = None, margin: int = 0):
    """A function ``L -> max RE`` against a fixed truth (its refocused images are computed once)."""
    depths = sweep_depths(camera) if depths is None else np.atleast_1d(np.asarray(depths, dtype=float))
    truth = refocusing_images(L_true, camera, depths=depths, margin=margin)

    def score(L_rec: np.ndarray) -> float:
        return refocusing_error_of_images(depths, refocusing_images(L_rec, camera, depths=depths, margin=margin) - truth,
                       truth)["max_re"]

    return score


def refocusing_error_of_images(depths: np.ndarray, diff: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    """The refocusing error at every depth from images already refocused: ``||diff_p|| / ||truth_p||``.

    ``diff`` and ``truth`` are ``(depths, y, x[, c])``: the refocused difference of the two light
    fields and the refocused truth; returns what :func:`refocusing_error` returns. Refused in one
    line where the truth is black at a depth (the error is undefined there).
    """
    axes = tuple(range(1, diff.ndim))
    norm_true = np.sqrt((truth**2).sum(axis=axes))
    if not (norm_true > 0).all():
        bad = float(depths[np.flatnonzero(~(norm_true > 0))[0]])
        raise FocalstackError(f"the true light field refocused at {bad:.4g} m is black: the refocusing error "
                              "is undefined")
    re = np.sqrt((diff**2).sum(axis=axes)) / norm_true
    return {"depths": depths, "re": re, "max_re": float(re.max()), "mean_re": float(re.mean())}


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise FocalstackError(f"the arrays to compare have shapes {a.shape} and {b.shape}")
    for name, arr in (("reconstruction", a), ("reference", b)):
        if not np.isfinite(arr).all():
            raise FocalstackError(f"the {name} contains NaN or infinite values")
    return a, b


def _data_range(b: np.ndarray, data_range: float | None) -> float:
    if data_range is None:
        data_range = float(b.max() - b.min())
    if not data_range > 0:
        raise FocalstackError(f"data_range must be positive (the reference is constant?), got {data_range}")
    return float(data_range)


def psnr(image_true: np.ndarray, image_test: np.ndarray, *, data_range: float | None = None) -> float:
    r"""Peak signal-to-noise ratio of ``image_test`` against ``image_true`` [dB].

    .. math:: \mathrm{PSNR} = 10 \log_{10} \frac{R^2}{\mathrm{MSE}}, \qquad
              \mathrm{MSE} = \frac{1}{n} \sum_k (t_k - s_k)^2

    accumulated in float64; ``inf`` for identical images. The argument order is
    scikit-image's ``peak_signal_noise_ratio(image_true, image_test, *, data_range)``.

    Parameters
    ----------
    image_true : ndarray
        The ground truth ``t``.
    image_test : ndarray
        The image ``s`` to score, of the same shape.
    data_range : float, optional
        ``R``, in the images' units. Default: the truth's ``max - min`` (scikit-image
        takes the range of the dtype instead, 1 or 2 for floats), so that the PSNR of
        a radiance image does not depend on its units.

    Raises
    ------
    FocalstackError
        For different shapes, NaN or infinite values, or a data range that is not
        positive (a constant truth without ``data_range``).
    """
    test, true = _pair(image_test, image_true)
    mse = float(np.mean((test - true) ** 2))
    r = _data_range(true, data_range)
    return float("inf") if mse == 0 else float(10 * np.log10(r**2 / mse))


def ssim(image_true: np.ndarray, image_test: np.ndarray, *, data_range: float | None = None) -> float:
    """Structural similarity of ``image_test`` to ``image_true`` (scikit-image, 7x7 window, float64).

    The argument order and ``data_range`` default are those of :func:`psnr`. A trailing
    axis of 3 is treated as colour channels.
    """
    from skimage.metrics import structural_similarity

    test, true = _pair(image_test, image_true)
    channel_axis = -1 if (true.ndim == 3 and true.shape[-1] == 3) else None
    return float(structural_similarity(test, true, data_range=_data_range(true, data_range),
                                       channel_axis=channel_axis))


def crop_to_margin(data: np.ndarray, margin: int, keep: int) -> np.ndarray:
    """Light-field data ``[v, u, y, x, (c)]`` with ``margin`` pixels per side cut down to ``keep``."""
    drop = margin - keep
    return data if drop == 0 else data[:, :, drop:-drop, drop:-drop]


def check_comparable(lf_rec: LightField, lf_true: LightField) -> None:
    """Refuse light fields of different grids or channel counts, in one line."""
    check_same_camera(lf_rec.camera, lf_true.camera, aspects=("grid",), what="the light fields differ in")
    if lf_rec.channels != lf_true.channels:
        raise FocalstackError(f"the light fields differ in channels: {lf_rec.channels} against the truth's "
                              f"{lf_true.channels}")


def common_grid(lf_rec: LightField, lf_true: LightField) -> tuple[np.ndarray, np.ndarray, int]:
    """Both light fields cropped to their common margin, and that margin."""
    check_comparable(lf_rec, lf_true)
    margin = min(lf_rec.margin, lf_true.margin)
    return (crop_to_margin(lf_rec.data, lf_rec.margin, margin), crop_to_margin(lf_true.data, lf_true.margin, margin),
            margin)


#: Why a constant true light field gets no PSNR or SSIM (both are relative to its data range).
UNDEFINED_QUALITY = "PSNR and SSIM are undefined: the true light field is constant (its data range is 0)"


def view_quality(lf_rec: LightField, lf_true: LightField, *, structural: bool = True) -> dict[str, Any]:
    """PSNR and SSIM of every open sub-aperture view on the reference field of view.

    Each view is scored against its true view with the data range of the whole true
    light field (so views are comparable). Returns ``psnr`` and ``ssim`` as
    ``(n_v, n_u)`` arrays (NaN at closed cells), their means over the open views and
    ``psnr_central`` / ``ssim_central`` of the central view. For a constant true light
    field (no data range) the arrays are NaN, the numbers ``None`` and ``undefined``
    says why. ``structural=False`` skips SSIM (its arrays stay NaN), the costly part.
    """
    check_comparable(lf_rec, lf_true)
    cam = lf_true.camera
    rec, true = lf_rec.interior(), lf_true.interior()
    out_psnr = np.full(cam.views, np.nan)
    out_ssim = np.full(cam.views, np.nan)
    cq, cp = central_view(cam)
    open_true = true[cam.open_cells]
    if not open_true.max() > open_true.min():
        # A constant truth (the uniform scene) has no data range: PSNR and SSIM are undefined, RE is not.
        return {"psnr": out_psnr, "ssim": out_ssim, "psnr_mean": None, "ssim_mean": None, "psnr_central": None,
                "ssim_central": None, "central_view": [cq, cp], "undefined": UNDEFINED_QUALITY}
    data_range = _data_range(open_true, None)
    for q, p in np.argwhere(cam.open_cells):
        out_psnr[q, p] = psnr(true[q, p], rec[q, p], data_range=data_range)
        if structural:
            out_ssim[q, p] = ssim(true[q, p], rec[q, p], data_range=data_range)
    return {"psnr": out_psnr, "ssim": out_ssim, "psnr_mean": float(np.nanmean(out_psnr)),
            "ssim_mean": float(np.nanmean(out_ssim)) if structural else None, "psnr_central": float(out_psnr[cq, cp]),
            "ssim_central": float(out_ssim[cq, cp]) if structural else None, "central_view": [cq, cp]}


def central_view(camera: Camera) -> tuple[int, int]:
    """The open cell nearest the aperture centre (row, column)."""
    q, p = np.nonzero(camera.open_cells)
    k = int(np.argmin(camera.v_coords[q] ** 2 + camera.u_coords[p] ** 2))
    return int(q[k]), int(p[k])


#: A max RE within this factor of the truth's own noise floor is limited by the truth (the project's rule): it is
#: marked so in tables and figures, and scoring it warns.
TRUTH_LIMITED_FACTOR = 4.0


class TruthFloorWarning(UserWarning):
    """A score within :data:`TRUTH_LIMITED_FACTOR` of the truth's own noise floor: the truth limits it."""


def recorded_truth_floor(lf_true: LightField) -> float | None:
    """The max-RE noise floor a rendered truth records (``sampling.lightfield.predicted_floor``), or ``None``.

    ``focalstack render`` (and :func:`focalstack.render_scene`) measure it from two pilot renders
    when they choose the truth's spp.
    """
    record = lf_true.provenance.get("sampling") if isinstance(lf_true.provenance, dict) else None
    for key in ("lightfield", "predicted_floor", "max_re"):
        record = record.get(key) if isinstance(record, dict) else None
    return float(record) if isinstance(record, (int, float)) and np.isfinite(record) else None


def score_lightfield(lf_rec: LightField, lf_true: LightField, *, depths: np.ndarray | None = None,
                     truth_floor: float | None = None) -> dict[str, Any]:
    """Everything ``focalstack score`` reports: the RE sweep and the view quality.

    The refocus sweep works on the margin both light fields share; the views are
    scored on the reference field of view. Returns ``re`` (list of ``{"depth", "re"}``),
    ``max_re``, ``mean_re``, ``psnr`` / ``ssim`` (central view), their means over the
    views (``None`` for a constant truth, with the reason under ``undefined``), the
    central view, the margin, the truth's max-RE floor (``truth_floor_max_re``: the one given, else
    :func:`recorded_truth_floor`, else ``None``) and, for plotting, the raw ``sweep`` and
    ``quality`` dictionaries. A max RE below :data:`TRUTH_LIMITED_FACTOR` times that floor
    warns (:class:`TruthFloorWarning`): the truth's own noise, not the reconstruction, sets it.
    """
    rec_data, true_data, margin = common_grid(lf_rec, lf_true)
    sweep = refocusing_error(rec_data, true_data, lf_true.camera, depths=depths, margin=margin)
    quality = view_quality(lf_rec, lf_true)
    floor = recorded_truth_floor(lf_true) if truth_floor is None else float(truth_floor)
    if floor is not None and sweep["max_re"] < TRUTH_LIMITED_FACTOR * floor:
        warnings.warn(TruthFloorWarning(
            f"max refocusing error {sweep['max_re']:.4g} is within {TRUTH_LIMITED_FACTOR:g}x of the truth's own noise "
            f"floor {floor:.4g}: the truth limits this score (render the truth with more samples, e.g. "
            f"focalstack render --lightfield-spp auto --truth-re-target {floor / 4:.2g})"), stacklevel=2)
    return {
        "re": [{"depth": float(z), "re": float(e)} for z, e in zip(sweep["depths"], sweep["re"])],
        "max_re": sweep["max_re"], "mean_re": sweep["mean_re"],
        "psnr": quality["psnr_central"], "ssim": quality["ssim_central"],
        "psnr_mean": quality["psnr_mean"], "ssim_mean": quality["ssim_mean"],
        "central_view": quality["central_view"], "margin": margin, "truth_floor_max_re": floor,
        **({"undefined": quality["undefined"]} if "undefined" in quality else {}),
        "sweep": sweep, "quality": quality,
    }


#: Decibels between the PSNR of two independent truths scored against each other and that of one
#: truth against the noise-free field: the difference of two carries twice the variance.
PAIR_TO_FLOOR_DB = 10 * np.log10(2.0)


def truth_noise_floor(lf_a: LightField, lf_b: LightField, *, depths: np.ndarray | None = None) -> dict[str, Any]:
    r"""The Monte Carlo noise floor of a rendered truth, from two renders with different seeds.

    Two renders ``L_a = L + n_a`` and ``L_b = L + n_b`` of one scene differ by pure noise
    (:math:`E[n] = 0`, ``n_a`` and ``n_b`` independent with the variance of one render),
    so :math:`\|F_p(L_a - L_b)\|^2 \approx 2 \|F_p n\|^2`: the refocusing error of one
    against the other is :math:`\sqrt 2` times the truth's own floor

    .. math:: RE_0(p) = \|F_p n\| / \|F_p L\| \approx RE(L_a; L_b)(p) / \sqrt 2 ,

    and the views' PSNR is :data:`PAIR_TO_FLOOR_DB` (3.01 dB) below theirs. The floor
    is what is reported: it is the RE of a perfect reconstruction scored against one
    noisy truth, and, the truth's noise being independent of a reconstruction's error,
    it adds in quadrature, :math:`RE_{measured}^2 \approx RE^2 + RE_0^2`. The
    refocused images average the open views, so the measured :math:`RE_0` holds
    whatever correlation between views there is (none is assumed). The pair's own
    numbers are returned too. The data range of the PSNR is ``L_b``'s, as
    :func:`view_quality` takes it: noise widens it a little, so at a few samples per
    pixel the PSNR floor reads slightly high.

    Parameters
    ----------
    lf_a, lf_b : LightField
        Two renders of the same light field with independent seeds (``lf_b`` as the truth).
    depths : array_like or None
        Object distances [m] of the sweep; default :func:`sweep_depths`.

    Returns
    -------
    dict
        ``re`` (floor per depth), ``max_re`` / ``mean_re`` (its maximum and mean over the
        depths, as the refocusing error reports), ``psnr`` (floor of every view,
        ``(n_v, n_u)``, NaN at closed cells), ``psnr_central`` and ``psnr_min`` (worst
        open view) [dB], ``None`` for a constant truth, ``depths`` [m] and ``pair``
        (``max_re``, ``mean_re`` and ``psnr_central`` of ``lf_a`` scored against ``lf_b``).
    """
    rec_data, true_data, margin = common_grid(lf_a, lf_b)
    sweep = refocusing_error(rec_data, true_data, lf_b.camera, depths=depths, margin=margin)
    quality = view_quality(lf_a, lf_b, structural=False)
    re = sweep["re"] / np.sqrt(2.0)
    views = quality["psnr"] + PAIR_TO_FLOOR_DB
    defined = "undefined" not in quality
    return {"depths": sweep["depths"], "re": re, "max_re": float(re.max()), "mean_re": float(re.mean()),
            "psnr": views, "psnr_central": quality["psnr_central"] + PAIR_TO_FLOOR_DB if defined else None,
            "psnr_min": float(np.nanmin(views)) if defined else None,
            "pair": {"max_re": sweep["max_re"], "mean_re": sweep["mean_re"], "psnr_central": quality["psnr_central"]}}
