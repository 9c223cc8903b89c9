"""Render a scene into a focal stack and a ground-truth light field (``DESIGN.md`` sections 1, 2, 7).

:func:`render_scene` builds the Mitsuba scene of a :class:`focalstack.scenes.Scene` with the
two sensor plugins, renders the focal stack (``S[i, y, x]``, all planes in each
``mi.render`` call) and the light field (``L[v, u, y, x]``, all open views in each
call) and returns them as :class:`focalstack.files.FocalStack` and
:class:`focalstack.files.LightField` with their camera and provenance.

Large renders are split into passes of at most :data:`MAX_SAMPLES_PER_PASS`
samples (so memory stays bounded and progress is real). Pass ``k`` of render
``stream`` uses the seed ``SeedSequence([seed, stream, k])`` and the passes are
averaged in float64 in a fixed order, so a seed fixes the result bit for bit on a
given device and variant (LLVM), at any spp. Within a pass, the film adds a pixel's
samples (consecutive lanes) in float32 with atomic scatter-adds; Dr.Jit's LLVM
backend runs the lanes in blocks of :data:`LLVM_BLOCK_SIZE` on its threads, and a
pixel whose samples straddle two blocks gets them in a thread-dependent order
(measured: relative differences up to 1e-6 at 160 spp, 3e-4 at 32768). So every
pass traces a power of two of at most :data:`LLVM_BLOCK_SIZE` samples per pixel,
which keeps each pixel inside one block (:func:`pass_plan`). CUDA variants reduce
in hardware order and are not bit for bit reproducible.
Both sensor dictionaries are available on their own (:func:`stack_sensor`,
:func:`lightfield_sensor`) for hand-made scenes.

The ground-truth depth of the central view (:func:`central_depth`) is ray cast, not
sampled: one ray per pixel from the aperture centre through the pixel centre, so it is
deterministic and costs one intersection per pixel.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from focalstack import checks, scenes
from focalstack.camera import Camera
from focalstack.errors import FocalstackError
from focalstack.files import DepthTruth, FocalStack, LightField
from focalstack.noise import MC_VARIANCE_KEY
from focalstack.progress import progress_bar
from focalstack.provenance import new_render_id, provenance
from focalstack.render import set_variant
from focalstack.render.film import tile_grid
from focalstack.scenes.scene import Scene

#: Most samples traced by one ``mi.render`` call (one pass); fixed so that results do not
#: depend on the machine.
MAX_SAMPLES_PER_PASS = 1 << 23
#: Lanes per work block of Dr.Jit's LLVM backend (``jit_llvm_block_size()``, 16384 in Dr.Jit 1.5):
#: a pass of a power of two up to this many samples per pixel keeps every pixel's samples in one block.
LLVM_BLOCK_SIZE = 1 << 14

#: Mitsuba sampler of the stack and the light field. ``bench/sampling.py`` (issue 21; 48 px, 5 x 5 views,
#: 4 and 16 spp per pass) measured the others. ``stratified`` and ``ldsampler`` passes under-predict their
#: error against a high-spp reference (``stratified`` by 15-22 % on the disks' light field, ``ldsampler`` by
#: 67-72 % at 4 spp per pass, two seeds), which would falsify the variance the weighting divides by. ``multijitter`` keeps
#: it on the disks (within 5 %) and reaches the same floor in 1.2-1.3 x less time on the disks' light field,
#: 1.6-2.5 x on their stack and 1.9-4.7 x on the room's, but it stays ``independent``: full-size light fields
#: get 1-2 spp per pass (:func:`pass_plan`), where no sampler stratifies anything; the pass plan's powers of
#: two are not all counts ``multijitter`` takes (32, 128, 512 become 35, 132, 528; ``ldsampler`` and
#: ``orthogonal`` also round 1 up to 4); the pass-spread variance assumes a per-sample variance that does not
#: depend on the pass size, which stratified passes of unequal size break; and on the path-traced room the
#: check scatters too much to confirm it (``independent`` 0.84-1.10, ``multijitter`` 0.70-1.58).
#: ``tests/render/test_sampler_variance.py`` checks that this sampler's passes predict the error.
SAMPLER = "independent"

#: Seed streams of the two renders.
STACK_STREAM, LIGHTFIELD_STREAM = 0, 1
#: Seed streams of the two pilot stack renders of :func:`pilot_noise` (independent of the final renders).
PILOT_STREAMS = (2, 3)
#: Seed streams of the two pilot light-field renders of :func:`pilot_lightfields`.
LIGHTFIELD_PILOT_STREAMS = (4, 5)
#: Key of the per-view Monte Carlo variance in a rendered light field's provenance.
VIEW_VARIANCE_KEY = "mc_variance_per_view"
#: Names (Mitsuba ids) of the light-field sensor beside the stack's (:data:`focalstack.scenes.SENSOR_ID`), and of
#: the one-view light-field sensor whose pinhole rays give the depth truth.
LIGHTFIELD_SENSOR = "lightfield_sensor"
DEPTH_SENSOR = "central_pinhole"
#: How the depth truth is made, for its provenance.
DEPTH_METHOD = ("ray cast (Mitsuba ray_intersect), one ray per pixel at the pixel centre from the aperture centre "
                "u = v = 0 (the central view's pinhole) towards the reference plane's conjugate of the pixel; Z is "
                "the camera-frame z of the first surface hit, +inf where the ray meets nothing")


def _csv(values) -> str:
    return ", ".join(repr(float(v)) for v in values)


def film(width: int, height: int, variant: str) -> dict[str, Any]:
    """An ``hdrfilm`` of float32 radiance with a box filter (a pixel = mean of its samples)."""
    mono = "_mono" in variant
    return {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"},
            "pixel_format": "luminance" if mono else "rgb", "component_format": "float32",
            "sample_border": False}


def stack_sensor(camera: Camera, variant: str, *, grid: str = "physical", aperture: str = "disc",
                 cos4: bool = False) -> dict[str, Any]:
    """The ``focalstack`` sensor dictionary for ``camera``: planes side by side, weights ``w_i``."""
    n_y, n_x = camera.resolution
    sensor = {"type": "focalstack", "focal_length": camera.focal_length,
              "aperture_diameter": camera.aperture_diameter, "distances": _csv(camera.plane_distances),
              "weights": _csv(camera.weights), "pixel_pitch": camera.pixel_pitch,
              "reference_distance": camera.reference_distance, "grid": grid, "aperture": aperture,
              "cos4": bool(cos4), "film": film(camera.n_planes * n_x, n_y, variant),
              "sampler": {"type": SAMPLER}}
    if aperture == "cells":
        sensor |= {"views": f"{camera.views[0]}, {camera.views[1]}", "du": camera.du}
    return sensor


def lightfield_sensor(camera: Camera, variant: str, *, margin: int = 0) -> dict[str, Any]:
    """The ``lightfield`` sensor dictionary for ``camera`` on its reference plane."""

    rows, columns = tile_grid(camera.n_open)
    n_y, n_x = camera.resolution
    return {"type": "lightfield", "focal_length": camera.focal_length,
            "aperture_diameter": camera.aperture_diameter, "distance": camera.reference_distance,
            "pixel_pitch": camera.pixel_pitch, "views": f"{camera.views[0]}, {camera.views[1]}",
            "du": camera.du, "margin": int(margin),
            "film": film(columns * (n_x + 2 * margin), rows * (n_y + 2 * margin), variant),
            "sampler": {"type": SAMPLER}}


def depth_sensor(camera: Camera, variant: str) -> dict[str, Any]:
    """A one-view ``lightfield`` sensor (its only cell at the aperture centre) on the camera's field of view.

    Its :meth:`~focalstack.render.lightfield_sensor.LightFieldSensor.pinhole_rays` are the
    central view's rays of the camera's light field (same lens, plane and pitch); it is
    never rendered, so its film is never filled.
    """
    sensor = lightfield_sensor(camera, variant)
    n_y, n_x = camera.resolution
    return sensor | {"views": "1, 1", "du": camera.du, "film": film(n_x, n_y, variant)}


def central_depth(mi_scene, sensor) -> np.ndarray:
    """Camera-frame ``Z`` [m] of the first surface on each pixel's central pinhole ray, ``(n_y, n_x)`` float64.

    ``sensor`` is a ``lightfield`` sensor of the scene (:func:`depth_sensor`); its
    :meth:`pinhole_rays` from ``u = v = 0`` are intersected with the scene's shapes
    (every shape counts, emitters included: what the camera's first bounce sees).
    A ray that meets nothing gives ``+inf``. One ray per pixel, at the pixel centre:
    a point sample of the depth (a pixel that straddles an edge takes the depth of
    the surface under its centre), deterministic, no noise.
    """
    import drjit as dr

    rays = sensor.pinhole_rays(0.0, 0.0)
    si = mi_scene.ray_intersect(rays)
    local = sensor.world_transform().inverse() @ si.p
    z = dr.select(si.is_valid(), local.z, dr.inf)
    tile_x, tile_y = sensor.tile_size
    shape = (tile_y - 2 * sensor.margin, tile_x - 2 * sensor.margin)
    return np.array(z, dtype=np.float64).reshape(shape)


def load(scene_dict: dict[str, Any]):
    """``mi.load_dict`` with a plugin's own error (e.g. a bad sensor parameter) as one line."""
    import mitsuba as mi

    try:
        return mi.load_dict(scene_dict)
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        ours = [line for line in lines if "FocalstackError: " in line]
        message = ours[-1].split("FocalstackError: ", 1)[1] if ours else (lines[-1] if lines else str(exc))
        raise FocalstackError(f"Mitsuba cannot load the scene: {message}") from None


def pass_plan(pixels: int, spp: int, max_samples: int = MAX_SAMPLES_PER_PASS, *, min_passes: int = 1) -> list[int]:
    """Samples per pixel of each pass: powers of two, so that the result is bit for bit reproducible.

    Every pass holds ``cap`` samples per pixel, the largest power of two within
    ``max_samples // pixels`` (at least 1) and :data:`LLVM_BLOCK_SIZE`, while that many
    remain; the rest goes in one pass per binary digit, largest first (at most
    ``log2(cap)`` more passes). While there are fewer than ``min_passes`` passes the
    largest one (of at least 2 spp) is split in halves: independent passes are what
    the Monte Carlo variance is measured from (:func:`render_passes`).
    """
    if spp < 1:
        raise FocalstackError(f"spp must be a positive integer, got {spp}")
    fits = max(1, max_samples // pixels)
    cap = min(LLVM_BLOCK_SIZE, 1 << (fits.bit_length() - 1))
    full, rest = divmod(spp, cap)
    plan = [cap] * full + [1 << k for k in reversed(range(cap.bit_length())) if rest >> k & 1]
    while len(plan) < min_passes and max(plan) > 1:
        k = plan.index(max(plan))
        plan[k:k + 1] = [plan[k] // 2] * 2
    return plan


def pass_seed(seed: int, stream: int, index: int) -> int:
    """Seed of pass ``index`` of render ``stream``: independent streams from one user seed."""
    return int(np.random.SeedSequence([int(seed), int(stream), int(index)]).generate_state(1, np.uint32)[0])


@dataclass(frozen=True)
class Passes:
    r"""What :func:`render_passes` returns.

    Attributes
    ----------
    image : ndarray
        Mean over all samples, ``[height, width, channels]``.
    plan : list of int
        Samples per pixel of each pass.
    variance : ndarray or None
        Per-pixel Monte Carlo variance of ``image`` estimated from the spread of the
        independent passes (``None`` for a single pass): with pass means ``x_k`` of
        ``n_k`` samples and overall mean ``x``,
        :math:`\sum_k n_k (x_k - x)^2 / ((P - 1)\, n)`, unbiased for any pass sizes.
    """

    image: np.ndarray
    plan: list[int]
    variance: np.ndarray | None


def render_passes(mi_scene, sensor, spp: int, seed: int, stream: int, *, min_passes: int = 1,
                  on_pass: Callable[[int], None] | None = None) -> Passes:
    """Render ``spp`` samples per pixel in passes and average them (float64 accumulation)."""
    import mitsuba as mi

    width, height = sensor.film().crop_size()
    plan = pass_plan(int(width) * int(height), spp, min_passes=min_passes)
    total = squares = None
    for k, n in enumerate(plan):
        image = np.array(mi.render(mi_scene, sensor=sensor, spp=n, seed=pass_seed(seed, stream, k)),
                         dtype=np.float64)
        total = image * n if total is None else total + image * n
        squares = image**2 * n if squares is None else squares + image**2 * n
        if on_pass is not None:
            on_pass(n)
    mean = total / spp
    variance = None
    if len(plan) > 1:  # sum_k n_k (x_k - x)^2 = sum_k n_k x_k^2 - n x^2
        variance = np.maximum(squares - spp * mean**2, 0.0) / ((len(plan) - 1) * spp)
    return Passes(mean, plan, variance)


def film_to_stack(image: np.ndarray, camera: Camera) -> np.ndarray:
    """``[n_y, N n_x, c]`` film (planes side by side) to ``S[i, y, x(, c)]``."""
    n_y, n_x = camera.resolution
    stack = image.reshape(n_y, camera.n_planes, n_x, -1).transpose(1, 0, 2, 3)
    return np.ascontiguousarray(stack[..., 0] if stack.shape[-1] == 1 else stack, dtype=np.float32)


def film_to_lightfield(image: np.ndarray, camera: Camera, margin: int) -> np.ndarray:
    """Tiled film of open views to ``L[v, u, y, x(, c)]`` with zeros in the closed cells."""

    rows, columns = tile_grid(camera.n_open)
    th, tw = camera.resolution[0] + 2 * margin, camera.resolution[1] + 2 * margin
    tiles = image.reshape(rows, th, columns, tw, -1).transpose(0, 2, 1, 3, 4).reshape(rows * columns, th, tw, -1)
    data = np.zeros((*camera.views, th, tw, tiles.shape[-1]), dtype=np.float32)
    data[camera.open_cells] = tiles[:camera.n_open]
    return data[..., 0] if data.shape[-1] == 1 else data


@dataclass(frozen=True)
class PilotNoise:
    """What :func:`pilot_noise` measured.

    Attributes
    ----------
    spp : int
        Samples per pixel of each pilot render.
    noise : ndarray
        Relative rms Monte Carlo noise of each plane at ``spp``, shape ``(N,)``.
    seconds : float
        Wall time of both pilot renders [s].
    """

    spp: int
    noise: np.ndarray
    seconds: float


def pilot_noise(scene: "Scene", *, spp: int = 4) -> PilotNoise:
    r"""Relative Monte Carlo noise of each plane of the focal stack, from two cheap renders.

    Two independent renders ``S^a``, ``S^b`` of the stack at ``spp`` samples per pixel
    (seed streams :data:`PILOT_STREAMS` of the scene's seed, the scene's grid) differ by
    pure noise, :math:`E[d] = 0` and :math:`\mathrm{Var}\,d = 2\,\mathrm{Var}\,S` for
    :math:`d = S^a - S^b`, so plane ``i``'s relative rms noise is

    .. math:: \sigma_i = \sqrt{\langle d_i^2 \rangle / 2} \,/\, \langle (S^a_i + S^b_i)/2 \rangle

    (means over the plane's pixels and channels). It falls as :math:`1/\sqrt{spp}`,
    which is what :func:`focalstack.design.sampling.spp_for_noise` extrapolates.

    Raises
    ------
    FocalstackError
        When a plane is black (no relative noise is defined).
    """

    settings, camera = scene.render, scene.camera
    set_variant(settings.variant)
    sensor = stack_sensor(camera, settings.variant, grid=settings.grid, aperture=settings.aperture, cos4=settings.cos4)
    (a, b), seconds = _pilot_pair(scene, sensor, spp, PILOT_STREAMS)
    a, b = (film_to_stack(image, camera).astype(np.float64) for image in (a, b))
    axes = tuple(range(1, a.ndim))
    signal = ((a + b) / 2).mean(axis=axes)
    if not (signal > 0).all():
        dark = int(np.argmin(signal))
        raise FocalstackError(f"plane {dark + 1} of the pilot render is black: no relative noise target can be met")
    noise = np.sqrt(((a - b) ** 2).mean(axis=axes) / 2) / signal
    return PilotNoise(int(spp), noise, seconds)


def _pilot_pair(scene: "Scene", sensor: dict[str, Any], spp: int, streams: tuple[int, int]):
    """Two films of ``sensor`` in ``scene`` at ``spp``, seed streams ``streams``, and their wall time [s]."""

    mi_scene = load(scenes.mitsuba_scene(scene, sensor))
    mi_sensor = mi_scene.sensors()[0]
    start = time.perf_counter()
    images = [render_passes(mi_scene, mi_sensor, spp, scene.render.seed, stream).image for stream in streams]
    return images, time.perf_counter() - start


def pilot_lightfields(scene: "Scene", *, spp: int = 1) -> tuple[LightField, LightField, float]:
    r"""Two independent renders of the light field at ``spp`` (seed streams :data:`LIGHTFIELD_PILOT_STREAMS`).

    Their difference is pure Monte Carlo noise, which
    :func:`focalstack.recon.metrics.truth_noise_floor` turns into the truth's noise floor at
    ``spp`` (``focalstack render --lightfield-spp auto`` extrapolates it as
    :math:`1/\sqrt{spp}`). Returns both light fields and the wall time of the two renders [s].
    """

    settings, camera = scene.render, scene.camera
    set_variant(settings.variant)  # before the sensor's plugin module is imported
    sensor = lightfield_sensor(camera, settings.variant, margin=settings.margin)
    images, seconds = _pilot_pair(scene, sensor, spp, LIGHTFIELD_PILOT_STREAMS)
    a, b = (LightField(film_to_lightfield(image, camera, settings.margin), camera, settings.margin) for image in images)
    return a, b, seconds


@dataclass
class Rendered:
    """The products of :func:`render_scene`; ``seconds`` maps ``"stack"``/``"lightfield"``/``"depth"`` to wall time [s].

    ``depth`` is the ground-truth depth of the central view (:func:`central_depth`), when asked for.
    """

    stack: FocalStack
    lightfield: LightField | None
    seconds: dict[str, float] = field(default_factory=dict)
    depth: DepthTruth | None = None


def render_scene(scene: "Scene", *, lightfield: bool = True, progress: bool = False,
                 sampling: dict[str, Any] | None = None, lightfield_spp: int | None = None,
                 render_id: str | None = None, depth: bool = True) -> Rendered:
    """Render the focal stack (and the light field) of ``scene`` with its render settings.

    Parameters
    ----------
    scene : scenes.Scene
        A loaded scene (camera, render settings, objects).
    lightfield : bool, default True
        Also render the ground-truth light field on the reference plane.
    progress : bool, default False
        Report progress over the samples of both renders (:func:`focalstack.progress.progress_bar`).
    sampling : dict, optional
        How the views and spp were chosen (``focalstack render``), recorded in the provenance.
    lightfield_spp : int, optional
        Samples per pixel and view of the light field; default the scene's ``render.spp``
        (that of the stack).
    render_id : str, optional
        The render id to record (default a new one): a stack rendered on its own to pair
        with the light field of an earlier render of the same scene (a study's one truth
        and its many designs) takes that render's id, so that
        :func:`focalstack.provenance.warn_if_different_renders` judges them one render.
    depth : bool, default True
        Also ray cast the ground-truth depth of the central view (:func:`central_depth`,
        one ray per pixel; :class:`focalstack.files.DepthTruth` with the same render id).

    Returns
    -------
    Rendered
        Stack and light field with their cameras and provenance (one ``render_id``
        for both, scene, spp (each file its own), seed, variant, Mitsuba and Dr.Jit
        versions, passes, render time, and the Monte Carlo variance from the spread of
        the passes: per plane for the stack, per open view for a light field rendered
        in two or more passes).
    """
    import drjit as dr
    import mitsuba as mi

    settings, camera = scene.render, scene.camera
    set_variant(settings.variant)
    scene_dict = scenes.mitsuba_scene(scene, stack_sensor(camera, settings.variant, grid=settings.grid,
                                                          aperture=settings.aperture, cos4=settings.cos4))
    if lightfield:
        scene_dict[LIGHTFIELD_SENSOR] = lightfield_sensor(camera, settings.variant, margin=settings.margin)
    if depth:
        scene_dict[DEPTH_SENSOR] = depth_sensor(camera, settings.variant)
    mi_scene = load(scene_dict)
    sensors = {s.id(): s for s in mi_scene.sensors()}  # by their keys in the scene dictionary

    jobs = [("stack", sensors[scenes.SENSOR_ID], STACK_STREAM, settings.spp)]
    if lightfield:
        jobs.append(("lightfield", sensors[LIGHTFIELD_SENSOR], LIGHTFIELD_STREAM, settings.spp if lightfield_spp is None
                     else checks.integer("lightfield_spp", lightfield_spp, minimum=1)))
    common = dict(render_id=render_id or new_render_id(), scene=scene.name, scene_file=str(scene.path),
                  scene_source=scene.source,
                  seed=settings.seed, variant=settings.variant, integrator=settings.integrator,
                  mitsuba=mi.__version__, drjit=dr.__version__)
    if sampling is not None:
        common["sampling"] = sampling
    images, records, seconds = {}, {}, {}
    samples = sum(spp * int(np.prod(s.film().crop_size())) for _, s, _, spp in jobs)
    with progress_bar(total=samples, unit="sample", unit_scale=True, enabled=progress, desc="render") as bar:
        for name, sensor, stream, spp in jobs:
            bar.set_description(name)
            pixels = int(np.prod(sensor.film().crop_size()))
            start = time.perf_counter()
            # The stack in at least two passes: their spread is the Monte Carlo variance the solvers weight by.
            # The light field's passes are left as they were (its pixels too); when there are two or more,
            # their spread is recorded as its noise.
            passes = render_passes(mi_scene, sensor, spp, settings.seed, stream,
                                   min_passes=2 if name == "stack" else 1,
                                   on_pass=lambda n, p=pixels: bar.update(n * p))
            images[name] = passes.image
            seconds[name] = time.perf_counter() - start
            extra = {}
            if name == "stack" and passes.variance is not None:
                per_plane = film_to_stack(passes.variance, camera).astype(np.float64)
                extra[MC_VARIANCE_KEY] = per_plane.mean(axis=tuple(range(1, per_plane.ndim))).tolist()
            if name == "lightfield" and passes.variance is not None:
                per_view = film_to_lightfield(passes.variance, camera, settings.margin)[camera.open_cells]
                # One number per open view (row-major order of the open cells): the mean over its pixels.
                extra[VIEW_VARIANCE_KEY] = per_view.astype(np.float64).mean(
                    axis=tuple(range(1, per_view.ndim))).tolist()
            records[name] = provenance(**common, sensor=name, spp=spp, passes=passes.plan, seed_stream=stream,
                                       render_seconds=round(seconds[name], 3), **extra)

    stack = FocalStack(film_to_stack(images["stack"], camera), camera, settings.grid, records["stack"],
                       {"render": {"aperture": settings.aperture, "cos4": settings.cos4}})
    field_ = None
    if lightfield:
        field_ = LightField(film_to_lightfield(images["lightfield"], camera, settings.margin), camera,
                            settings.margin, records["lightfield"])
    truth = None
    if depth:
        start = time.perf_counter()
        z = central_depth(mi_scene, sensors[DEPTH_SENSOR])
        seconds["depth"] = time.perf_counter() - start
        truth = DepthTruth.from_depth(z, camera, provenance(**common, sensor="central pinhole", rays_per_pixel=1,
                                                            method=DEPTH_METHOD,
                                                            render_seconds=round(seconds["depth"], 3)))
    return Rendered(stack, field_, seconds, truth)
