"""The Python API's render, with the command line's defaults: the truth at the spp its own noise floor needs.

:func:`focalstack.render.pipeline.render_scene` renders what it is told (the light field at the
stack's spp unless given another). ``focalstack render`` chooses the truth's spp from two pilot
renders (``--lightfield-spp auto``, :func:`auto_lightfield_spp`), so that the truth's own noise
does not limit the scores; :func:`render_scene` here does the same, so that a script gets the
numbers the command line gets. A truth rendered at the stack's few samples scores every
reconstruction against its own noise.
"""

from __future__ import annotations

import math

from focalstack.design.sampling import MAX_AUTO_SPP, spp_for_noise
from focalstack.recon.metrics import truth_noise_floor
from focalstack.render.pipeline import Rendered, pilot_lightfields
from focalstack.render.pipeline import render_scene as render_as_told
from focalstack.scenes import Scene

#: Most samples (stack and light field together) an automatic spp may trace: 2^32, about what the
#: shipped room at 512 px and its automatic views cost at 90 spp (an hour on two cores).
MAX_AUTO_SAMPLES = 1 << 32
#: Samples per pixel and view of each of the two pilot light-field renders of ``--lightfield-spp auto``:
#: two renders at 1 spp cost 2 spp of the light field and measure its noise on every pixel of every view.
LIGHTFIELD_PILOT_SPP = 1
#: Default truth noise floor ``--lightfield-spp auto`` aims for, as the max refocusing error over the sweep:
#: 10 % of the 0.04 the demo's reconstructions reach, so it raises such an RE by 0.5 % (in quadrature).
TRUTH_RE_TARGET = 0.004
#: Default floor of the worst view's PSNR [dB] (rms noise 1 % of the data range): 15 dB above the
#: demo's 24.8 dB, so it lowers such a PSNR by 0.14 dB.
TRUTH_PSNR_TARGET = 40.0


def auto_lightfield_spp(scene, *, re_target: float, psnr_target: float, pilot_spp: int = LIGHTFIELD_PILOT_SPP,
                        stack_samples: int = 0, max_samples: int = MAX_AUTO_SAMPLES) -> tuple[int, str, dict]:
    r"""Samples per pixel and view of the ground-truth light field for its own noise floor.

    :func:`focalstack.render.pipeline.pilot_lightfields` renders the light field twice at
    ``pilot_spp`` with independent seeds and :func:`focalstack.recon.metrics.truth_noise_floor`
    measures the truth's floor at that spp: the refocusing error :math:`RE_0` of the
    noise itself (max over the sweep depths; the refocused images average the open
    views, and the pair measures that average's noise as it is) and the PSNR of the
    worst view. Both follow :math:`1/\sqrt{spp}` in rms, so

    .. math:: spp = \max\left(\lceil spp_p (RE_0 / RE_t)^2 \rceil,\;
              \lceil spp_p\, 10^{(PSNR_t - PSNR_0)/10} \rceil\right)

    (:func:`focalstack.design.sampling.spp_for_noise` on each), capped at
    :data:`focalstack.design.sampling.MAX_AUTO_SPP` and at what ``max_samples`` leaves after
    the stack's ``stack_samples``. A constant truth (no data range) is judged on the RE
    alone. Returns the spp, a one-line reason and the record for the provenance.
    """

    camera, margin = scene.camera, scene.render.margin
    pixels = camera.n_open * (camera.resolution[0] + 2 * margin) * (camera.resolution[1] + 2 * margin)
    cap = max(1, min(MAX_AUTO_SPP, (max_samples - stack_samples) // pixels))
    a, b, seconds = pilot_lightfields(scene, spp=pilot_spp)
    floor = truth_noise_floor(a, b)
    spp, needed = spp_for_noise([floor["max_re"]], pilot_spp, re_target, max_spp=cap)
    binds = "the RE floor"
    if floor["psnr_min"] is not None:  # PSNR as a relative rms, 10^(-PSNR/20) of the data range
        by_view = spp_for_noise([10 ** (-floor["psnr_min"] / 20)], pilot_spp, 10 ** (-psnr_target / 20), max_spp=cap)
        if by_view[1] > needed:
            (spp, needed), binds = by_view, "the PSNR floor"
    gain = pilot_spp / spp  # variance ratio of the render to the pilot
    predicted = {"max_re": floor["max_re"] * math.sqrt(gain), "mean_re": floor["mean_re"] * math.sqrt(gain),
                 "psnr_min": None if floor["psnr_min"] is None else floor["psnr_min"] - 10 * math.log10(gain),
                 "psnr_central": None if floor["psnr_central"] is None
                 else floor["psnr_central"] - 10 * math.log10(gain)}
    view = "PSNR undefined (constant truth)" if predicted["psnr_min"] is None else \
        f"worst view PSNR {floor['psnr_min']:.1f} -> {predicted['psnr_min']:.1f} dB"
    reason = (f"light-field spp {spp}: pilot 2 x {pilot_spp} spp in {seconds:.2f} s, truth noise floor max RE "
              f"{floor['max_re']:.3g} -> {predicted['max_re']:.3g} predicted, {view} (targets RE {re_target:g}, "
              f"PSNR {psnr_target:g} dB; {binds} sets the spp)")
    if needed > spp:
        reason += (f" (the targets need {needed} spp, over the cap of {cap} = min({MAX_AUTO_SPP}, what "
                   f"{max_samples / 1e9:.2g} G samples leave after the stack); --lightfield-spp {needed} renders it)")
    record = {"spp": spp, "spp_rule": "auto", "re_target": re_target, "psnr_target_db": psnr_target,
              "pilot_spp": pilot_spp, "pilot_floor": {key: floor[key] for key in predicted},
              "predicted_floor": predicted, "binding": binds, "spp_needed": needed, "spp_cap": cap,
              "pilot_seconds": round(seconds, 3)}
    return spp, reason, record


def choose_lightfield_spp(loaded: Scene, lightfield_spp: str | int, *, re_target: float,
                           psnr_target: float) -> tuple[int, str, dict]:
    """The light field's spp (``auto``: :func:`auto_lightfield_spp`), the one-line reason and the sampling record."""
    camera, settings = loaded.camera, loaded.render
    if lightfield_spp == "auto":
        return auto_lightfield_spp(
            loaded, re_target=re_target, psnr_target=psnr_target,
            stack_samples=settings.spp * camera.n_planes * camera.resolution[0] * camera.resolution[1])
    lf_spp = settings.spp if lightfield_spp == "same" else lightfield_spp
    rule = "same as the stack" if lightfield_spp == "same" else "--lightfield-spp"
    return lf_spp, f"light-field spp {lf_spp} ({rule})", {"spp": lf_spp, "spp_rule": rule}



def render_scene(scene: Scene, *, lightfield: bool = True, lightfield_spp: int | str = "auto",
                 truth_re_target: float = TRUTH_RE_TARGET, truth_psnr_target: float = TRUTH_PSNR_TARGET,
                 progress: bool = False, render_id: str | None = None) -> Rendered:
    """Render ``scene``'s focal stack and its ground-truth light field as ``focalstack render`` does.

    Parameters
    ----------
    scene : focalstack.scenes.Scene
        A loaded scene (:func:`focalstack.scenes.load_scene`); the stack is rendered at its ``render.spp``.
    lightfield : bool, default True
        Also render the ground-truth light field.
    lightfield_spp : int, "auto" or "same", default "auto"
        The light field's samples per pixel and view: ``"auto"`` chooses them for the truth's
        noise floor (:func:`auto_lightfield_spp`), ``"same"`` takes the stack's.
    truth_re_target, truth_psnr_target : float
        The floor ``"auto"`` aims for: max refocusing error (default :data:`TRUTH_RE_TARGET`)
        and worst-view PSNR [dB] (default :data:`TRUTH_PSNR_TARGET`).
    progress : bool, default False
        Report the render's progress.
    render_id : str, optional
        See :func:`focalstack.render.pipeline.render_scene`.

    Returns
    -------
    Rendered
        The stack and light field; the light field's provenance records how its spp was chosen
        (``sampling.lightfield``: rule, pilot and predicted floor).
    """
    spp, record = None, None
    if lightfield:
        spp, _, record = choose_lightfield_spp(scene, lightfield_spp, re_target=truth_re_target,
                                               psnr_target=truth_psnr_target)
    return render_as_told(scene, lightfield=lightfield, progress=progress, lightfield_spp=spp,
                          sampling=None if record is None else {"lightfield": record}, render_id=render_id)
