"""focalstack renderer: Mitsuba 3 sensor plugins for the transparent focal stack.

Importing this package has no side effects. Mitsuba (and Dr.Jit) are imported only
when a variant is chosen with :func:`set_variant`, which first points Dr.Jit at a
usable libLLVM (:func:`focalstack.render.llvm.configure`, a no-op when
``DRJIT_LIBLLVM_PATH`` is set). Code that imports Dr.Jit without a variant calls
:func:`focalstack.render.llvm.configure` itself first.
"""

import importlib
import os
import sys

from focalstack.errors import FocalstackError
from focalstack.render import llvm
from focalstack.threads import THREADS_ENV, apply_thread_count

#: Sensor plugin name -> (module, class); the one list of what set_variant registers.
PLUGINS = {
    "focalstack": ("focalstack.render.focalstack_sensor", "FocalStackSensor"),
    "lightfield": ("focalstack.render.lightfield_sensor", "LightFieldSensor"),
    "ranging_pair": ("focalstack.render.ranging_sensor", "RangingPairSensor"),
}

_registered: set[str] = set()


def require_renderer() -> None:
    """Fail at once, before any output is made, when Mitsuba or Dr.Jit is not installed.

    Raises ``ModuleNotFoundError`` (the CLI names the ``focalstack[render]`` extra) without
    importing either, so that :func:`set_variant` can still point Dr.Jit at libLLVM first.
    """
    from importlib.util import find_spec

    for module in ("drjit", "mitsuba", "trimesh"):
        if find_spec(module) is None:
            raise ModuleNotFoundError(f"No module named {module!r}", name=module)


def set_variant(name: str) -> None:
    """Select the Mitsuba variant ``name`` and register the sensor plugins for it (once per variant).

    Only JIT variants (``llvm_*``, ``cuda_*``) are accepted: the plugins trace
    vectorised kernels. The plugin modules subclass the current variant's
    ``mi.Sensor``, so they are (re)imported here for each new variant.
    """
    llvm.configure()  # before Dr.Jit loads: LLVM 15 crashes it (DESIGN.md section 8)
    first_load = "drjit" not in sys.modules  # else its pool is sized already (a sweep task pins it to 1)
    import mitsuba as mi

    jit = [v for v in mi.variants() if v.startswith(("llvm_", "cuda_"))]
    if name not in jit:
        raise FocalstackError(f"variant {name!r} is not available; JIT variants here: {', '.join(jit)}")
    try:
        mi.set_variant(name)
    except Exception as exc:  # e.g. a cuda_* variant without a GPU or driver
        raise FocalstackError(f"cannot use Mitsuba variant {name!r}: {str(exc).splitlines()[0]}") from None
    if first_load and THREADS_ENV in os.environ:  # --threads: Dr.Jit's pool (now loaded), like Mitsuba's own -t
        apply_thread_count()
    if name in _registered:
        return
    for plugin, (module_name, class_name) in PLUGINS.items():
        module = importlib.import_module(module_name)
        if _registered:  # a second variant: rebuild the classes on its mi.Sensor
            module = importlib.reload(module)
        mi.register_sensor(plugin, getattr(module, class_name))
    _registered.add(name)
