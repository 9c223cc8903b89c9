r"""A disk cache of the studies' renders: one ground-truth light field per scene, one focal stack per design.

A study at the original scale compares many camera designs (plane counts, placement
rules) of one scene. Their focal stacks differ, the scene does not: the ground-truth
light field is ray traced **once** (:func:`ensure_truth`, at its own spp, chosen for
its own noise) and each design's stack on its own (:func:`ensure_stack`, no light
field), all written atomically under ``<out>/renders/`` and reused by every point of
every study and by every rerun (a file that exists is read, never traced again).

Layout (one folder per render; its name is its key, its files record how they were made)::

    renders/truth-<scene>-<n>px-<v>v-<rule><N>-m<margin>-<spp>spp-s<seed>/lightfield.exr
    renders/truth-.../floor.json          the truth's noise floor (measured or predicted)
    renders/stack-<scene>-<n>px-<v>v-<rule><N>-<spp>spp-s<seed>/stack.exr
    renders/truth-<scene>-<n>px-<v>v-<rule><N>-own-<spp>spp-s<seed>/   a design's own truth (own_truths),
    renders/stack-<scene>-<n>px-<v>v-<rule><N>-own-<spp>spp-s<seed>/   and its stack, paired with it

Pairing. The light field is rendered on the reference plane of one design, the
scene's own placement (:func:`truth_design`); every stack records the truth's
``render_id`` (:func:`focalstack.render.pipeline.render_scene`'s ``render_id``), so
:func:`focalstack.provenance.warn_if_different_renders` sees one scene (the
stack's Monte Carlo noise is independent of the light field's, as within one render).
A design whose reference plane (its last plane) lies elsewhere gets the truth on its
own reference plane by the exact ray relation of ``DESIGN.md`` section 3,

.. math:: L_d(x, u) = L_t\big(s\,x - (1 - s)\,u,\; u\big), \qquad s = F_t / F_d ,

sampled with cubic splines (:func:`design_truth`; the truth is rendered with the extra
margin this needs, :func:`truth_margin`). Radiance is constant along a ray, so only the
interpolation is approximate: ``tests/test_study_renders.py`` scores it against a
light field ray traced directly on the other plane (twice a pair of renders' difference on
the disks' rings). Where designs of other reference planes are compared with each other, as
the design study's are, that error would count against every design but the truth's own:
:attr:`RenderSpec.own_truths` ray traces each such design's truth on its own plane instead
(:func:`ensure_own_truth`), its noise floor predicted as the shared truth's is, and pairs its
stack with it.

Noise floor. The issue's definition is two truth renders with different seeds scored
against each other (:func:`focalstack.recon.metrics.truth_noise_floor`), which costs a
second light field. :func:`predicted_noise_floor` scores instead two cheap pilot renders
at :data:`PILOT_SPP` (independent seed streams,
:func:`focalstack.render.pipeline.pilot_lightfields`) and scales their floor by
:math:`\sqrt{spp_p / spp}`: the variance of a Monte Carlo mean is exactly inversely
proportional to its samples, so the expected squared norm of the refocused noise is
too (this is the extrapolation ``focalstack render --lightfield-spp auto`` makes). The
per-view variance the renderer records is no substitute: it is a mean over the margin
too, where refocusing reads little, and predicted the floor 35 % low on the disks.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from focalstack import checks
from focalstack.camera import grid_centres
from focalstack.errors import FocalstackError
from focalstack.files import LightField, read_lightfield, read_stack, write_lightfield, write_stack
from focalstack.lightfield.products import luminance
from focalstack.output import write_json
from focalstack.recon.metrics import truth_noise_floor
from focalstack.render.pipeline import pilot_lightfields, render_scene
from focalstack.studies.study import study_scene

#: Renders traced by this process, by kind (``"truth"``, ``"pair"``, ``"stack"``): a rerun over a full cache adds none.
TRACED: Counter = Counter()
#: How the truth noise floor of a truth is obtained: a second render with another seed, or the recorded variance.
FLOOR_METHODS = ("measured", "predicted")
#: Seed offset of the second truth render of a measured floor.
PAIR_SEED_OFFSET = 1
#: Samples per pixel and view of each pilot render of :func:`predicted_noise_floor`.
PILOT_SPP = 2
#: The designs every truth serves (its margin is theirs, so one truth serves every study): both rules, 2-20 planes.
MARGIN_DESIGNS = tuple((rule, count) for rule in ("fourier", "uniform") for count in range(2, 21))
#: Extra margin [px] the cubic spline of :func:`design_truth` reads beyond a sample.
SPLINE_REACH = 2
#: Prefix of the ``rule`` of a design given by its plane distances (:func:`explicit_design`).
EXPLICIT = "at:"


def explicit_design(distances: Sequence[float]) -> tuple[str, int]:
    """The ``(rule, count)`` of a design given by its plane distances [m] (ascending, the last the reference
    plane): the cache serves it as it serves a rule's (``rule`` is :data:`EXPLICIT` and the distances)."""
    d = [float(x) for x in distances]
    return EXPLICIT + ",".join(repr(x) for x in d), len(d)


def explicit_distances(rule: str) -> list[float] | None:
    """The plane distances of an :func:`explicit_design`'s ``rule``; ``None`` for a placement rule."""
    return [float(x) for x in rule[len(EXPLICIT):].split(",")] if rule.startswith(EXPLICIT) else None


def design_key(rule: str, count: int) -> str:
    """The design's part of a cache folder name: ``<rule><N>``, or ``at<N>-<hash>`` for an explicit design."""
    if explicit_distances(rule) is None:
        return f"{rule}{count}"
    return f"at{count}-{hashlib.sha1(rule.encode()).hexdigest()[:10]}"


@dataclass(frozen=True)
class RenderSpec:
    """What fixes a study's renders of one scene.

    Attributes
    ----------
    scene : str
        A shipped scene (its optics; ``resolution`` and ``views`` replace its grid).
    resolution, views : int
        Pixels and views per side.
    spp : int
        Samples per pixel of every focal stack.
    lightfield_spp : int
        Samples per pixel and view of the ground-truth light field (chosen for its own noise).
    seed : int
        Seed of every render (the stacks' and the truth's seed streams differ).
    extra_margin : int
        Pixels of truth margin beyond :func:`truth_margin`'s, for explicit designs (:func:`explicit_design`)
        whose reference plane lies beyond those of :data:`MARGIN_DESIGNS`.
    own_truths : bool
        Every design whose reference plane is not the truth's is scored against a light field ray traced on its
        own plane (:func:`ensure_own_truth`), not against the truth resampled along the rays: the resampling's
        error (module docstring) is then in no design's score. One more light field per such design.
    """

    scene: str
    resolution: int
    views: int
    spp: int
    lightfield_spp: int
    seed: int = 0
    extra_margin: int = 0
    own_truths: bool = False

    def scene_for(self, rule: str, count: int, *overrides: str):
        """The scene at this size with the ``(rule, count)`` placement (or an :func:`explicit_design`'s
        planes, graphene then opaque) and the stack's spp and seed."""
        render = [f"render.spp={self.spp}", f"render.seed={self.seed}", *overrides]
        distances = explicit_distances(rule)
        if distances is not None:
            planes = "[" + ", ".join(f"{{distance = {d!r}, layers = 1}}" for d in distances) + "]"
            return study_scene(self.scene, resolution=self.resolution, views=self.views,
                               overrides=[f"camera.planes={planes}", *render])
        return study_scene(self.scene, resolution=self.resolution, views=self.views, planes=count, rule=rule,
                           overrides=render)

    def to_dict(self) -> dict[str, Any]:
        out = {"scene": self.scene, "resolution": self.resolution, "views": self.views, "spp": self.spp,
               "lightfield_spp": self.lightfield_spp, "seed": self.seed}
        return (out | ({"extra_margin": self.extra_margin} if self.extra_margin else {})
                | ({"own_truths": True} if self.own_truths else {}))


def truth_design(spec: RenderSpec) -> tuple[str, int]:
    """The ``(rule, count)`` of the scene's own placement: the reference plane the truth is rendered on."""
    planes = study_scene(spec.scene, resolution=spec.resolution, views=spec.views).source["camera"]["planes"]
    return str(planes.get("rule", "fourier")), int(planes["count"])


def _scale(truth_camera, camera) -> float:
    return float(truth_camera.reference_distance / camera.reference_distance)


@lru_cache(maxsize=16)
def truth_margin(spec: RenderSpec) -> int:
    r"""Margin [px] of the truth: that of every design of :data:`MARGIN_DESIGNS` after the shift to its plane.

    Design ``d``'s sample at :math:`x` (its margin ``m_d`` included) reads the truth at
    :math:`s x - (1 - s) u`, at most :math:`|s| (n/2 + m_d) dx + |1 - s| u_{max}` from the
    axis; :data:`SPLINE_REACH` more pixels feed the spline.
    """
    reference = spec.scene_for(*truth_design(spec))
    margin = reference.render.margin
    for rule, count in MARGIN_DESIGNS:
        scene = spec.scene_for(rule, count)
        cam, s = scene.camera, _scale(reference.camera, scene.camera)
        half = max(cam.resolution) / 2 + scene.render.margin
        u_max = float(max(np.abs(cam.u_coords).max(), np.abs(cam.v_coords).max()))
        reach = s * half + abs(1 - s) * u_max / cam.pixel_pitch
        margin = max(margin, math.ceil(reach - max(cam.resolution) / 2) + (SPLINE_REACH if s != 1 else 0))
    return int(margin) + int(spec.extra_margin)


def truth_dir(root: str | Path, spec: RenderSpec) -> Path:
    rule, count = truth_design(spec)
    return Path(root) / (f"truth-{spec.scene}-{spec.resolution}px-{spec.views}v-{rule}{count}-m{truth_margin(spec)}-"
                         f"{spec.lightfield_spp}spp-s{spec.seed}")


def own_truth_dir(root: str | Path, spec: RenderSpec, rule: str, count: int) -> Path:
    """The folder of design ``(rule, count)``'s own truth (:func:`ensure_own_truth`)."""
    return Path(root) / (f"truth-{spec.scene}-{spec.resolution}px-{spec.views}v-{design_key(rule, count)}-own-"
                         f"{spec.lightfield_spp}spp-s{spec.seed}")


@lru_cache(maxsize=64)
def has_own_truth(spec: RenderSpec, rule: str, count: int) -> bool:
    """Whether design ``(rule, count)`` is scored against a truth of its own: ``spec.own_truths`` and a reference
    plane that is not the shared truth's."""
    if not spec.own_truths:
        return False
    reference = spec.scene_for(*truth_design(spec)).camera
    return _scale(reference, spec.scene_for(rule, count).camera) != 1.0


def stack_dir(root: str | Path, spec: RenderSpec, rule: str, count: int) -> Path:
    own = "-own" if has_own_truth(spec, rule, count) else ""  # paired with its own truth: its record names that one
    return Path(root) / (f"stack-{spec.scene}-{spec.resolution}px-{spec.views}v-{design_key(rule, count)}{own}-"
                         f"{spec.spp}spp-s{spec.seed}")


def _truth_scene(spec: RenderSpec, seed: int):
    rule, count = truth_design(spec)
    return spec.scene_for(rule, count, f"render.margin={truth_margin(spec)}", f"render.seed={seed}")


def ensure_truth(root: str | Path, spec: RenderSpec, *, floor: str = "predicted") -> Path:
    """Ray trace the truth light field once (and its design's stack), unless on disk; return its folder.

    ``floor``: how ``floor.json`` gets the truth's noise floor (:data:`FLOOR_METHODS`):
    ``"measured"`` renders a second light field with seed ``seed + 1`` and scores the
    pair (:func:`focalstack.recon.metrics.truth_noise_floor`), ``"predicted"`` uses
    :func:`predicted_noise_floor`. Both are written when measured.
    """

    checks.choice("floor", floor, FLOOR_METHODS)
    folder = truth_dir(root, spec)
    path = folder / "lightfield.exr"
    if not path.exists():
        result = render_scene(_truth_scene(spec, spec.seed), lightfield=True, lightfield_spp=spec.lightfield_spp)
        TRACED["truth"] += 1
        write_lightfield(path, result.lightfield)
        stack_path = stack_dir(root, spec, *truth_design(spec)) / "stack.exr"
        if not stack_path.exists():  # the same render's stack is this design's stack
            write_stack(stack_path, result.stack)
    floor_path = folder / "floor.json"
    record = json.loads(floor_path.read_text()) if floor_path.exists() else {}
    if "predicted" not in record or (floor == "measured" and "measured" not in record):
        truth = load_truth(str(path))
        record["predicted"] = predicted_noise_floor(_truth_scene(spec, spec.seed), spec.lightfield_spp)
        if floor == "measured":
            pair = render_scene(_truth_scene(spec, spec.seed + PAIR_SEED_OFFSET), lightfield=True,
                                lightfield_spp=spec.lightfield_spp).lightfield
            TRACED["pair"] += 1
            measured = truth_noise_floor(*(replace(lf, data=luminance(lf.data, lf.channels)) for lf in (pair, truth)))
            record["measured"] = {k: measured[k] for k in ("max_re", "mean_re", "psnr_central", "psnr_min")} | {
                "re": np.asarray(measured["re"]).tolist(), "method": f"second render, seed {spec.seed + PAIR_SEED_OFFSET}"}
        record["spec"] = spec.to_dict()
        write_json(floor_path, record)
    return folder


def ensure_own_truth(root: str | Path, spec: RenderSpec, rule: str, count: int) -> Path:
    """Ray trace the light field of design ``(rule, count)`` on its own reference plane once (the design scene's own
    margin, the truth's spp and seed), with its predicted noise floor, unless on disk; return its folder."""
    folder = own_truth_dir(root, spec, rule, count)
    path = folder / "lightfield.exr"
    scene = spec.scene_for(rule, count)
    if not path.exists():
        write_lightfield(path, render_scene(scene, lightfield=True, lightfield_spp=spec.lightfield_spp).lightfield)
        TRACED["truth"] += 1
    floor_path = folder / "floor.json"
    if not floor_path.exists():
        write_json(floor_path, {"predicted": predicted_noise_floor(scene, spec.lightfield_spp),
                                "spec": spec.to_dict(), "design": [rule, count]})
    return folder


def scored_truth_dir(root: str | Path, spec: RenderSpec, rule: str, count: int) -> Path:
    """The folder of the truth design ``(rule, count)`` is scored against (made if missing): its own
    (:func:`has_own_truth`) or the shared one."""
    if has_own_truth(spec, rule, count):
        return ensure_own_truth(root, spec, rule, count)
    return ensure_truth(root, spec)


def ensure_stack(root: str | Path, spec: RenderSpec, rule: str, count: int) -> Path:
    """Ray trace the stack of design ``(rule, count)`` once, paired with the truth it is scored against, unless on
    disk; return its file."""

    path = stack_dir(root, spec, rule, count) / "stack.exr"
    if path.exists():
        return path
    truth_path = scored_truth_dir(root, spec, rule, count) / "lightfield.exr"
    render_id = load_truth(str(truth_path)).provenance.get("render_id")
    result = render_scene(spec.scene_for(rule, count), lightfield=False, render_id=render_id)
    TRACED["stack"] += 1
    stack = result.stack
    stack = replace(stack, provenance={**stack.provenance, "truth": str(truth_path), "design": [rule, count]})
    write_stack(path, stack)
    return path


def prepare(root: str | Path, spec: RenderSpec, designs: Sequence[Sequence[Any]], *,
            floor: str = "predicted") -> dict[str, Any]:
    """Every render of ``spec`` (the truth, then the stack of each ``(rule, count)`` design) on disk;
    what a report states about them (:func:`describe`)."""
    ensure_truth(root, spec, floor=floor)
    for rule, count in designs:
        ensure_stack(root, spec, rule, count)
    return describe(root, spec, designs)


def describe(root: str | Path, spec: RenderSpec, designs: Sequence[Sequence[Any]]) -> dict[str, Any]:
    """The data of ``spec`` as a summary states them: sizes, spp, render times and the truth's noise floor."""
    folder = truth_dir(root, spec)
    truth = load_truth(str(folder / "lightfield.exr"))
    floor = json.loads((folder / "floor.json").read_text())
    stacks = {design_key(rule, count): read_stack(stack_dir(root, spec, rule, count) / "stack.exr").provenance
              for rule, count in designs}
    own = {}
    for rule, count in designs:
        if has_own_truth(spec, rule, count):
            own_folder = ensure_own_truth(root, spec, rule, count)
            own[design_key(rule, count)] = {
                "lightfield_seconds": load_truth(str(own_folder / "lightfield.exr")).provenance.get("render_seconds"),
                "floor": _floors(json.loads((own_folder / "floor.json").read_text()))}
    return {"data": "ray traced (Mitsuba 3)", "scene": spec.scene, "resolution": spec.resolution, "views": spec.views,
            "open_views": truth.camera.n_open, "stack_spp": spec.spp, "lightfield_spp": spec.lightfield_spp,
            "seed": spec.seed, "truth_margin": truth.margin, "truth_design": list(truth_design(spec)),
            "designs": [[str(rule), int(count)] for rule, count in designs],
            "lightfield_seconds": truth.provenance.get("render_seconds"),
            "stack_seconds": {k: p.get("render_seconds") for k, p in stacks.items()},
            "floor": _floors(floor), **({"own_truths": own} if own else {})}


def _floors(record: dict[str, Any]) -> dict[str, Any]:
    """A ``floor.json`` record without its per-depth curves and its spec."""
    return {k: {n: v for n, v in rec.items() if n != "re"} for k, rec in record.items() if k not in ("spec", "design")}


def floor_value(description: dict[str, Any], key: str = "max_re", *, design: Sequence[Any] | None = None
                ) -> tuple[float, str]:
    """The truth's noise floor ``key`` of :func:`describe`'s record: measured where it was, else predicted; with
    ``design`` (``(rule, count)``), that of the truth the design is scored against (its own, where it has one)."""
    own = description.get("own_truths", {})
    name = None if design is None else design_key(*design)
    floors = own[name]["floor"] if name in own else description["floor"]
    method = "measured" if "measured" in floors else "predicted"
    return float(floors[method][key]), method


@lru_cache(maxsize=2)
def load_truth(path: str) -> LightField:
    """The truth light field of ``path``, read once per process."""
    truth = read_lightfield(path)
    truth.data.setflags(write=False)
    return truth


@lru_cache(maxsize=4)
def design_truth(root: str, spec: RenderSpec, rule: str, count: int) -> tuple[Any, LightField]:
    r"""The scene of design ``(rule, count)`` and the truth (luminance) on its reference plane, with its margin.

    Each open view is sampled at :math:`s x - (1 - s) u` (module docstring) by a cubic
    spline; at :math:`s = 1` (the truth's own design, or one whose last plane is the
    truth's) the truth is cropped, exactly. A design with a truth of its own
    (:func:`has_own_truth`) gets that light field, ray traced on its plane.
    """
    from scipy.ndimage import map_coordinates

    scene = spec.scene_for(rule, count)
    cam, margin = scene.camera, scene.render.margin
    if has_own_truth(spec, rule, count):
        own = load_truth(str(ensure_own_truth(root, spec, rule, count) / "lightfield.exr"))
        lf = LightField(luminance(own.data, own.channels), cam, own.margin, {**own.provenance, "own_plane": True})
        lf.data.setflags(write=False)
        return scene, lf
    truth = load_truth(str(truth_dir(root, spec) / "lightfield.exr"))
    data = luminance(truth.data, truth.channels)
    s = _scale(truth.camera, cam)
    shape = (cam.resolution[0] + 2 * margin, cam.resolution[1] + 2 * margin)
    out = np.zeros((*cam.views, *shape))
    if s == 1.0:
        k = truth.margin - margin
        out[:] = data[:, :, k:k + shape[0], k:k + shape[1]]
    else:

        pitch = cam.pixel_pitch
        ys, xs = (grid_centres(n, pitch) for n in shape)
        centre = (np.array(data.shape[2:]) - 1) / 2
        for q, p in zip(*np.nonzero(cam.open_cells)):
            u, v = cam.u_coords[p], cam.v_coords[q]
            rows = (s * ys - (1 - s) * v) / pitch + centre[0]
            cols = (s * xs - (1 - s) * u) / pitch + centre[1]
            if min(rows.min(), cols.min()) < SPLINE_REACH or rows.max() > data.shape[-2] - 1 - SPLINE_REACH \
                    or cols.max() > data.shape[-1] - 1 - SPLINE_REACH:
                raise FocalstackError(f"design {rule} {count}: its reference plane reads the truth beyond its "
                                      f"margin of {truth.margin} px (it serves the designs of MARGIN_DESIGNS)")
            grid = np.meshgrid(rows, cols, indexing="ij")
            out[q, p] = map_coordinates(data[q, p], grid, order=3, mode="nearest")
    record = {**truth.provenance, "resampled": {"from_reference_m": truth.camera.reference_distance,
                                                "to_reference_m": cam.reference_distance, "scale": s,
                                                "method": "cubic spline along the rays (DESIGN.md section 3)"}}
    lf = LightField(out, cam, margin, record)
    lf.data.setflags(write=False)
    return scene, lf


def predicted_noise_floor(scene, spp: int, *, pilot_spp: int = PILOT_SPP) -> dict[str, Any]:
    r"""The noise floor of ``scene``'s truth at ``spp``, predicted from two pilot renders at ``pilot_spp``.

    .. math:: RE_0(p;\, spp) = RE_0(p;\, spp_p)\, \sqrt{spp_p / spp}

    per sweep depth ``p`` (module docstring). Returns ``max_re``, ``mean_re``, ``re`` (per
    depth), ``pilot_spp``, ``pilot_seconds`` and ``method``.
    """

    a, b, seconds = pilot_lightfields(scene, spp=pilot_spp)
    TRACED["pilot"] += 2
    gray = [replace(lf, data=luminance(lf.data, lf.channels)) for lf in (a, b)]
    re = np.asarray(truth_noise_floor(*gray)["re"]) * math.sqrt(pilot_spp / spp)
    return {"max_re": float(re.max()), "mean_re": float(re.mean()), "re": re.tolist(), "pilot_spp": int(pilot_spp),
            "pilot_seconds": round(seconds, 3),
            "method": f"two pilot renders at {pilot_spp} spp, scaled by sqrt({pilot_spp}/{spp})"}
