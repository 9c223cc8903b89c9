"""Scene descriptions: TOML files of camera, planes, render settings and objects, and their builders.

:func:`load_scene` reads, overrides and validates a scene file (:mod:`~focalstack.scenes.loader`
documents the tables); :func:`mitsuba_scene` builds its Mitsuba dictionary once a variant is
set. The builders of each scene kind live in their own modules (:mod:`~focalstack.scenes.builders`).
"""

from focalstack.scenes.loader import (
                                      SCENE_DIR,
                                      SENSOR_ID,
                                      available,
                                      load_scene,
                                      mitsuba_scene,
                                      overrides_of,
                                      parse_override,
                                      planes_override,
                                      scene_path,
                                      view_grid_overrides,
)
from focalstack.scenes.scene import RENDER_DEFAULTS, RenderSettings, Scene

__all__ = ["RENDER_DEFAULTS", "SCENE_DIR", "SENSOR_ID", "RenderSettings", "Scene", "available", "load_scene",
           "mitsuba_scene", "overrides_of", "parse_override", "planes_override", "scene_path", "view_grid_overrides"]
