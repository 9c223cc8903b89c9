r"""Synthetic focal stacks: the stack a camera would record of a light field, ``S = W A L``.

The forward model of ``DESIGN.md`` section 3 applied to any light field
(:class:`focalstack.files.LightField`): the planes are chosen on the light field's own
grid and reference plane (:func:`synthesis_planes`), the stack is
:class:`focalstack.recon.operators.FocalStackOperator` applied to it, with detector noise
optionally added afterwards (:func:`synthesize_stack`). ``focalstack synth`` is its command.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from focalstack import checks
from focalstack.camera import Camera, Plane, required_margin
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.noise import NOISE_KEY, add_noise, noise_free_record
from focalstack.placement import RULES, near_for_reference, place_planes
from focalstack.provenance import provenance
from focalstack.recon.linop import apply_per_channel
from focalstack.recon.operators import FocalStackOperator

#: Relative distance within which a given plane is taken to be the light field's reference plane
#: (and moved onto it): 50 nm at 50 mm, far below any shear the grid resolves.
REFERENCE_SNAP = 1e-6


def synthesis_planes(camera: Camera, planes: str | int | Sequence[float] = "auto", *, rule: str = "fourier",
                     layers: int | None = None) -> tuple[Camera, dict]:
    """The camera of a synthetic stack from a light field on ``camera``, and how its planes were chosen.

    The stack shares the light field's grid, and its reference plane is the light
    field's reference plane ``F_ref``, so every plane is a shear
    ``b_i = F_ref/F_i - 1`` of the light field.

    Parameters
    ----------
    camera : Camera
        The light field's camera.
    planes : "auto", int or sequence of float
        ``"auto"``: the light field's own planes when it has several, else 5
        planes by ``rule``. An int ``N``: ``N`` planes by ``rule`` over the
        camera's working range; the rule fixes its own last plane ``F_N``, so when
        ``F_N != F_ref`` all distances are scaled by ``F_ref / F_N``. That keeps
        every ``alpha_i = F_i / F_N`` and so the rule's Fourier-slice angles, shears
        and weights (the stack is the one the rule's camera would record of a
        light field equal to this one on its reference plane); the focus
        distances move with the scale, which is recorded. A sequence: image
        distances [m], one of which must be ``F_ref`` (within a relative
        :data:`REFERENCE_SNAP`, then set to it).
    rule : {"fourier", "uniform"}
        Placement rule for a count.
    layers : int or None
        Graphene layers of each transparent plane (default 1). ``"auto"`` keeps
        the light field's planes as they are unless ``layers`` is given, which
        rebuilds them at the same distances. The last plane is opaque with the
        quantum efficiency of the light field's reference plane.
    """

    f_ref = camera.reference_distance
    spec = planes if isinstance(planes, str) else int(planes) if checks.is_integer(planes) else \
        [float(d) for d in np.ravel(planes)]
    record: dict = {"spec": spec}
    if isinstance(planes, str):
        if planes != "auto":
            raise FocalstackError(f"planes must be 'auto', a count or image distances, got {planes!r}")
        if camera.n_planes > 1 and layers is None:
            record.update(source="the light field's own planes", distances=camera.plane_distances.tolist())
            return camera, record
        planes = camera.plane_distances if camera.n_planes > 1 else 5
    if checks.is_integer(planes):
        checks.choice("placement rule", rule, RULES)
        if camera.working_range is None:
            raise FocalstackError("placing planes by a rule needs the light field's working range; "
                                  "give the image distances instead")
        placement = place_planes(camera.focal_length, *camera.working_range, int(planes), rule=rule)
        scale = f_ref / placement.distances[-1]
        if scale * placement.distances[0] <= camera.focal_length:
            # The reference plane is focused inside the range (an HCI import): scaling would put planes
            # inside the focal length, so the rule covers the part of the range in front of it instead.
            near = near_for_reference(camera.focal_length, camera.working_range[1], int(planes), f_ref, rule=rule)
            placement = place_planes(camera.focal_length, near, camera.working_range[1], int(planes), rule=rule)
            scale = f_ref / placement.distances[-1]
            record["covered_range"] = [near, camera.working_range[1]]
        distances = placement.distances * scale
        distances[-1] = f_ref
        record.update(rule=rule, working_range=list(camera.working_range),
                      rule_distances=placement.distances.tolist(), scale=float(scale))
    else:
        distances = np.sort(np.asarray(planes, dtype=float).ravel())
        match = np.isclose(distances, f_ref, rtol=REFERENCE_SNAP, atol=0)
        if not match.any():
            raise FocalstackError(f"the planes must include the light field's reference plane at "
                                  f"{f_ref:.9g} m ({f_ref * 1e3:.4f} mm, within {REFERENCE_SNAP:g} of it)")
        distances[match] = f_ref
    qe = camera.planes[camera.reference_index].absorption
    k = 1 if layers is None else layers
    stack_planes = [Plane.graphene(float(d), k) for d in distances[:-1]] + [Plane.opaque(float(distances[-1]), qe)]
    record["distances"] = [float(d) for d in distances]
    return camera.with_planes(stack_planes, reference_distance=f_ref), record


def synthesize_stack(lightfield: LightField, *, planes: str | int | Sequence[float] = "auto", rule: str = "fourier",
                     layers: int | None = None, noise=None, source: str | None = None):
    """A focal stack (grid ``"matched"``) from a light field through the analytic model ``S = W A L``.

    The planes come from :func:`synthesis_planes`; the operator is
    :class:`focalstack.recon.operators.FocalStackOperator` on the light field's own margin
    (pixels within ``required_margin - margin`` of the border see zeros outside
    the grid, recorded under ``synth.boundary``). The stack records its noise under ``noise``
    (:mod:`focalstack.noise`): none, or the detector noise of ``noise`` (a
    :class:`focalstack.noise.NoiseModel`), applied afterwards.
    """

    stack_camera, record = synthesis_planes(lightfield.camera, planes, rule=rule, layers=layers)
    op = FocalStackOperator(stack_camera, margin=lightfield.margin)
    data = apply_per_channel(op.forward, lightfield.data) if lightfield.channels > 1 else op.forward(lightfield.data)
    needed = required_margin(stack_camera)
    record["boundary"] = {"margin": lightfield.margin, "required_margin": needed,
                          "unexplained_border_px": max(0, needed - lightfield.margin)}
    made = provenance(source=source, model="FocalStackOperator (synthetic focal length, exact box kernels)",
                      source_provenance=lightfield.provenance)
    # The stack states its noise: none, or the detector noise added to it.
    stack = FocalStack(data, stack_camera, "matched", made, {"synth": record, NOISE_KEY: noise_free_record(),
                                                          "aperture": "cells"})
    return stack if noise is None else add_noise(stack, noise)
