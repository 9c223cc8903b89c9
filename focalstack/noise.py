r"""Detector noise as a separate, seeded step, and the noise record every focal stack can carry.

``DESIGN.md`` section 1 keeps noise out of the optics: a stack is rendered or
synthesised noise-free and noise is applied afterwards, so a noise study never
needs a re-render. The model is defined by a photon budget.

Photon budget ``P``
    The expected number of photo-electrons a pixel collects for a scene of
    radiance 1 seen with detection weight 1. A pixel with noise-free signal
    ``s`` (signal units: a uniform scene of radiance 1 gives ``s = w_i``)
    therefore expects ``P s`` electrons; the weights ``w_i`` already contain
    the absorption, the transmission of the planes in front and the irradiance
    factor, so the transparent planes collect far fewer electrons than the
    opaque sensor.

Per pixel, independently,

.. math::

    n \sim \operatorname{Poisson}(P s), \qquad r \sim \mathcal N(0, R^2), \qquad
    \tilde s = (n + r) / P,

with ``R`` the read noise in electrons (rms). The noisy signal ``\tilde s`` is
in signal units again, unbiased, with variance

.. math:: \operatorname{Var}\tilde s = s / P + (R / P)^2 .

The random numbers come from ``numpy.random.Generator(PCG64(seed))``, so a
seed reproduces a noisy stack bit for bit.

Which pixels
    Noise is drawn per pixel of the grid the stack is on. For a ``physical``-grid
    stack those are the detector pixels, as in the instrument; resample after adding
    noise. On a ``matched`` grid (rendered that way, or resampled by
    :func:`focalstack.recon.resample.to_reference_grid`) each reference pixel is treated as an
    independent detector pixel. A front plane magnified by ``M_i = F_ref/F_i > 1``
    really covers the reference field with only ``n^2 / M_i^2`` of its pixels, each
    spread over ``M_i^2`` reference pixels with one noise value; drawing them
    independently overstates that plane's information (its number of independent
    samples) by ``M_i^2``: 1.30 for plane 1 of the ``disks`` camera (``M_1 = 1.141``),
    falling to 1 at the reference plane.

The noise record
    What a stack's writer knows about its noise, under the header key ``noise``
    (:data:`NOISE_KEY`; :func:`noise_record_variance` reads it), one of

    ``{"model": "none"}``
        noise-free: the signal as computed (``focalstack synth`` without ``--photons``),
        rounded only by the file's float32;
    ``{"model": "gaussian", "sigma": [s_1, ..., s_N]}``
        white noise of standard deviation ``s_i`` per pixel of plane ``i``, in signal
        units (:func:`declare_noise`: any writer that knows its noise);
    ``{"model": "poisson+gaussian", "photons": P, "read_noise": R, "seed": ...}``
        the detector noise above, added by :func:`add_noise` (``focalstack synth --photons``).

    A rendered stack records its own Monte Carlo variance per plane instead, in its
    provenance (:data:`MC_VARIANCE_KEY`). A stack with neither has its noise estimated
    from the data (:func:`focalstack.recon.weighting.estimate_noise`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from focalstack.checks import check_keys, integer, number
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack

#: Key of the noise record in a focal stack's metadata ``extra``.
NOISE_KEY = "noise"
#: Key of the per-plane Monte Carlo variance in a rendered stack's provenance.
MC_VARIANCE_KEY = "mc_variance"
#: The models a noise record states (module docstring), and what each says about the data.
NOISE_MODELS = {"none": "noise-free", "gaussian": "declared", "poisson+gaussian": "detector"}


#: Negative values down to this fraction of the signal's largest magnitude count as zero: the FFT
#: round trip of the synthetic model leaves about 1e-16 of the scale beside exact zeros.
ROUND_OFF = 1e-9
#: Most expected electrons in one pixel, and the largest read noise [electrons rms]: 2^53, up to
#: which float64 counts are exact (far beyond any detector's full well).
MAX_ELECTRONS = float(2**53)


def nonnegative_signal(signal: np.ndarray, what: str) -> np.ndarray:
    """``signal`` as float64 with round-off negatives set to zero; refuse real negatives.

    Values in ``[-ROUND_OFF * max|signal|, 0)`` are rounding errors of a non-negative
    quantity (for example the FFT round trip of :class:`focalstack.recon.operators.FocalStackOperator`
    beside exact zeros) and become 0. ``what`` starts the one-line message, e.g.
    ``"lf.exr"`` or ``"noise: the signal"``.

    Raises
    ------
    FocalstackError
        For NaN or infinite values, or negatives beyond round-off (a reconstructed light
        field, for example): shot noise needs a non-negative expected count.
    """
    signal = np.asarray(signal, dtype=np.float64)
    if not np.isfinite(signal).all():
        raise FocalstackError(f"{what} contains NaN or infinite values")
    if not signal.size:
        return signal
    low, scale = float(signal.min()), float(np.abs(signal).max())
    if low >= 0:
        return signal
    if low >= -ROUND_OFF * scale:
        return np.maximum(signal, 0.0)
    count = int((signal < -ROUND_OFF * scale).sum())
    raise FocalstackError(
        f"{what} has {count} negative value{'s' if count > 1 else ''} (minimum {low:.3g}, {low / scale:.2g} of its "
        f"largest magnitude, beyond round-off {ROUND_OFF:g}): shot noise needs a non-negative signal; add noise to "
        "a rendered or non-negative light field (a reconstruction can undershoot zero), or leave out --photons")


@dataclass(frozen=True)
class NoiseModel:
    """Poisson shot noise for a photon budget plus Gaussian read noise.

    Parameters
    ----------
    photons : float
        Photon budget ``P``: expected photo-electrons per pixel for radiance 1 at
        detection weight 1 (dimensionless, > 0).
    read_noise : float, default 0.0
        Read noise ``R`` in electrons rms (>= 0).
    seed : int, default 0
        Seed of the ``PCG64`` generator (non-negative integer).
    """

    photons: float
    read_noise: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        photons = number("noise: the photon budget", self.photons, low=0)
        # float64 counts are exact up to MAX_ELECTRONS.
        read_noise = number("noise: the read noise [electrons]", self.read_noise, low=0, low_inclusive=True,
                            high=MAX_ELECTRONS)
        object.__setattr__(self, "photons", photons)
        object.__setattr__(self, "read_noise", read_noise)
        object.__setattr__(self, "seed", integer("noise: the seed", self.seed, minimum=0))

    def variance(self, signal: np.ndarray) -> np.ndarray:
        r"""Expected variance :math:`s/P + (R/P)^2` of the noisy signal, in signal units squared."""
        return np.asarray(signal, dtype=np.float64) / self.photons + (self.read_noise / self.photons) ** 2

    def apply(self, signal: np.ndarray) -> np.ndarray:
        """Draw one noisy realisation of ``signal`` (any shape, signal units) as float64.

        Negative values within round-off of zero are taken as zero (see
        :func:`nonnegative_signal`).

        Raises
        ------
        FocalstackError
            When the signal holds NaN, infinite or negative values beyond round-off (a
            Poisson mean must be a finite, non-negative number of electrons).
        """
        signal = nonnegative_signal(signal, "noise: the signal")
        if signal.size and self.photons * signal.max() > MAX_ELECTRONS:
            raise FocalstackError(
                f"noise: {self.photons:g} photons on a signal of up to {signal.max():.3g} expect "
                f"{self.photons * signal.max():.3g} electrons in a pixel, more than float64 counts exactly "
                f"({MAX_ELECTRONS:.3g}): use a smaller --photons")
        rng = np.random.Generator(np.random.PCG64(self.seed))
        electrons = rng.poisson(self.photons * signal).astype(np.float64)
        if self.read_noise > 0:
            electrons += rng.normal(0.0, self.read_noise, size=signal.shape)
        return electrons / self.photons

    def to_metadata(self) -> dict[str, Any]:
        """The ``noise`` record of a stack header (says what the numbers mean)."""
        return {
            "model": "poisson+gaussian",
            "photons": self.photons,
            "read_noise": self.read_noise,
            "seed": self.seed,
            "generator": "numpy PCG64",
            "definition": "photons: expected electrons per pixel for radiance 1 at weight 1; "
                          "read_noise: electrons rms; stored signal = (Poisson(photons*s) + N(0, read_noise^2)) / photons",
        }

    @classmethod
    def from_metadata(cls, record: Mapping[str, Any]) -> "NoiseModel":
        """Rebuild the model from the record written by :meth:`to_metadata`."""
        check_keys("metadata noise", record, ("model", "photons", "read_noise", "seed", "generator", "definition"),
                   ("photons", "read_noise", "seed"))
        if record.get("model", "poisson+gaussian") != "poisson+gaussian":
            raise FocalstackError(f"metadata noise: a detector noise record has model 'poisson+gaussian', got "
                                  f"{record['model']!r}")
        return cls(record["photons"], record["read_noise"], record["seed"])


def add_noise(stack: FocalStack, model: NoiseModel) -> FocalStack:
    """A copy of ``stack`` with detector noise, recorded under ``extra["noise"]``.

    Raises
    ------
    FocalstackError
        When the stack already carries noise (noise on noise would be recorded wrongly).
    """
    if stack.extra.get(NOISE_KEY, {"model": "none"}).get("model") != "none":
        raise FocalstackError("noise: this focal stack already carries noise; start from a noise-free stack")
    # Keep the stack's float precision, so the noisy stack in memory is the one its file holds.
    noisy = model.apply(stack.data).astype(np.result_type(stack.data.dtype, np.float32))
    if not np.isfinite(noisy).all():
        raise FocalstackError(f"noise: the noisy stack overflows {noisy.dtype} (read noise {model.read_noise:g} e- "
                              f"over {model.photons:g} photons): use a smaller --read-noise or a larger --photons")
    return replace(stack, data=noisy, extra={**stack.extra, NOISE_KEY: model.to_metadata()})


# ---------------------------------------------------------------------- the noise record
def noise_free_record() -> dict[str, Any]:
    """The record of a noise-free stack: ``{"model": "none"}`` with what it means."""
    return {"model": "none", "definition": "noise-free: the signal as computed, rounded to the file's precision"}


def declare_noise(stack: FocalStack, sigma: float | Any) -> FocalStack:
    """A copy of ``stack`` that declares its noise: white, ``sigma`` per pixel of each plane [signal units].

    ``sigma`` is one number for every plane or one per plane; all zero declares the stack
    noise-free (:func:`noise_free_record`). This is how a stack from elsewhere (another
    simulator, a calibrated detector) tells the solvers what its data are worth instead of
    having its noise estimated from the data.

    Raises
    ------
    FocalstackError
        For a negative, non-finite or wrongly sized ``sigma``.
    """
    n = stack.camera.n_planes
    values = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)) if np.ndim(sigma) == 0 else \
        np.asarray(sigma, dtype=float).ravel()
    if values.shape != (n,) or not (np.isfinite(values).all() and (values >= 0).all()):
        raise FocalstackError(f"noise: sigma must be one or {n} finite non-negative numbers (signal units), "
                              f"got {np.asarray(sigma).tolist()!r}")
    record = noise_free_record() if not values.any() else {
        "model": "gaussian", "sigma": [float(v) for v in values],
        "definition": "white noise of standard deviation sigma[i] per pixel of plane i, in signal units"}
    return replace(stack, extra={**stack.extra, NOISE_KEY: record})


def noise_record_variance(record: Mapping[str, Any], plane_means: np.ndarray) -> np.ndarray:
    """Mean noise variance of each plane that a noise record states (signal units squared).

    ``plane_means`` are the planes' mean signals (the detector model's variance grows with them).

    Raises
    ------
    FocalstackError
        For a record of an unknown model or with malformed entries (one line naming them).
    """
    means = np.asarray(plane_means, dtype=float)
    if not isinstance(record, Mapping):
        raise FocalstackError(f"metadata noise must be a table, got {type(record).__name__}")
    model = record.get("model", "poisson+gaussian")
    if model not in NOISE_MODELS:
        raise FocalstackError(f"metadata noise: unknown model {model!r} (choose from {', '.join(NOISE_MODELS)})")
    if model == "none":
        check_keys("metadata noise", record, ("model", "definition"))
        return np.zeros_like(means)
    if model == "gaussian":
        check_keys("metadata noise", record, ("model", "sigma", "definition"), ("sigma",))
        sigma = record["sigma"]
        if not (isinstance(sigma, list) and len(sigma) == means.size and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v >= 0 for v in sigma)):
            raise FocalstackError(f"metadata noise: sigma must be {means.size} finite non-negative numbers, "
                                  f"got {sigma!r}")
        return np.asarray(sigma, dtype=float) ** 2
    return NoiseModel.from_metadata(record).variance(np.maximum(means, 0.0))
