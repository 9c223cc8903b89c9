"""A real glass lens for the renderer: the thick plano-convex BK7 singlet of the validation's breaking configuration.

The focal-stack sensor's ideal thin lens is the model's lens; rendering through this
glass instead (sensor ``lens="none"``) adds the aberrations of a real lens
(:func:`focalstack.validation.cases.render_real_lens_stacks`). The design is
NumPy; :meth:`PlanoConvexLens.mesh` needs trimesh and :meth:`PlanoConvexLens.entries`
the Mitsuba variant to be set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from focalstack import checks
from focalstack.errors import FocalstackError
from focalstack.scenes.frame import mitsuba_mesh

if TYPE_CHECKING:
    import trimesh

#: Refractive index of Schott N-BK7 at the helium d line (587.6 nm).
BK7_IOR = 1.5168
#: Glass semi-diameter in units of the surface radius ``R``, and the edge thickness in units of ``R``.
LENS_SEMI_DIAMETER, LENS_EDGE_THICKNESS = 0.8, 0.1


@dataclass(frozen=True)
class PlanoConvexLens:
    r"""A thick plano-convex glass lens, convex side to the object, with the paraxial focal length ``f``.

    Design (lengths in metres, camera frame, object space at ``z > 0``): the front
    surface is a sphere of radius ``R`` with its vertex at ``z_front``, the back surface
    the plane ``z_back``; the centre thickness is ``t = z_front - z_back``. The thick-lens
    lensmaker's equation

    .. math:: \frac{1}{f} = (n - 1)\Big[\frac{1}{R_1} - \frac{1}{R_2}
              + \frac{(n - 1)\,t}{n R_1 R_2}\Big], \qquad R_1 = R,\ R_2 = \infty

    gives ``R = (n - 1) f`` for any ``t``. The principal planes lie at
    ``h = -f (n-1) t / (n R_2) = 0`` from the front vertex (``H`` on the front vertex)
    and ``h' = -f (n-1) t / (n R_1) = -t/n`` from the back vertex (``H'`` a distance
    ``t/n`` inside the glass). The lens is placed with ``H'`` on the aperture plane
    ``z = 0``, so image distances ``F`` count from ``H'`` exactly as in the thin-lens model;
    what is left is ``H`` at ``z = delta = t (n-1)/n`` instead of 0: the lens focuses
    plane ``F`` on ``z = 1/(1/f - 1/F) + delta``, a residual image-side defocus of
    ``(F/z)^2 delta`` (4 um for ``f = 50 mm``, ``t = 13 mm``, ``z = 0.5 m``).

    The focal-stack sensor with ``lens="none"`` traces the straight in-camera ray
    from the detector point through the aperture point ``(-u, -v, 0)``: the stop (and
    exit pupil) is the disc of diameter ``D`` on ``z = 0``, inside the glass
    between ``z_back = -t/n`` and the front surface. The glass semi-diameter is
    ``0.8 R`` and the edge ``0.1 R`` thick; the camera must be slower than
    ``f/(1.6 (n - 1))`` so that the stop fits (f/1.21 for BK7).

    Attributes
    ----------
    focal_length, aperture_diameter, ior : float
        ``f`` [m], stop diameter ``D`` [m], glass index ``n`` (air outside).
    radius, thickness, semi_diameter : float
        ``R``, ``t`` and the glass semi-diameter [m].
    """

    focal_length: float
    aperture_diameter: float
    ior: float = BK7_IOR

    def __post_init__(self) -> None:
        checks.number("lens.focal_length", self.focal_length, low=0.0)
        checks.number("lens.aperture_diameter", self.aperture_diameter, low=0.0)
        checks.number("lens.ior", self.ior, low=1.0)
        if self.aperture_diameter / 2 > 0.95 * self.semi_diameter:
            raise FocalstackError(f"a plano-convex lens of f = {self.focal_length * 1e3:.4g} mm and n = {self.ior:g} "
                                  f"is at most {2 * 0.95 * self.semi_diameter * 1e3:.4g} mm wide: the stop of "
                                  f"{self.aperture_diameter * 1e3:.4g} mm (f/{self.f_number:.3g}) does not fit; "
                                  f"use f/{self.focal_length / (1.9 * self.semi_diameter):.3g} or slower")

    @property
    def f_number(self) -> float:
        return self.focal_length / self.aperture_diameter

    @property
    def radius(self) -> float:
        return (self.ior - 1) * self.focal_length

    @property
    def semi_diameter(self) -> float:
        return LENS_SEMI_DIAMETER * self.radius

    @property
    def thickness(self) -> float:
        r = self.radius
        return r - math.sqrt(r * r - self.semi_diameter**2) + LENS_EDGE_THICKNESS * r

    @property
    def z_back(self) -> float:
        """``z`` of the flat back face [m]: ``H'`` (``t/n`` in front of it) on the aperture plane."""
        return -self.thickness / self.ior

    @property
    def z_front(self) -> float:
        """``z`` of the front vertex [m], also the object-side principal plane ``H``: ``delta = t (n-1)/n``."""
        return self.z_back + self.thickness

    @property
    def fresnel_transmission(self) -> float:
        r"""Paraxial transmission of the uncoated lens, ``(1 - r_0)^2`` with ``r_0 = ((n-1)/(n+1))^2`` per face."""
        return (1 - ((self.ior - 1) / (self.ior + 1)) ** 2) ** 2

    def mesh(self, *, rings: int = 96, sections: int = 256) -> "trimesh.Trimesh":
        """The closed glass mesh in the scene frame, with per-corner normals (smooth on the sphere).

        The front cap is tessellated on ``rings`` circles equally spaced in ``sin``
        of the polar angle and ``sections`` azimuths: the largest facet deviates from
        the sphere by about ``(2 pi rho / sections)^2 / (8 R)`` (a few um here).
        """
        import trimesh

        r, rho, c = self.radius, self.semi_diameter, self.z_front - self.radius  # c: centre of curvature
        phi = np.linspace(0, 2 * np.pi, sections, endpoint=False)
        ring = np.linspace(0, rho, rings + 1)
        # vertices: cap apex, cap rings, back centre, back rim (z_back)
        ring_xyz = [np.stack([a * np.cos(phi), a * np.sin(phi), np.full(sections, c + math.sqrt(r * r - a * a))], -1)
                    for a in ring[1:]]
        rim_back = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.full(sections, self.z_back)], -1)
        vertices = np.concatenate([[[0.0, 0.0, self.z_front]], *ring_xyz, [[0.0, 0.0, self.z_back]], rim_back])
        k = np.arange(sections)
        k1 = (k + 1) % sections
        at = lambda i, j: 1 + i * sections + j  # noqa: E731 (vertex of cap ring i, azimuth j)
        cap = [np.stack([np.zeros(sections, int), at(0, k), at(0, k1)], -1)]
        for i in range(rings - 1):
            cap += [np.stack([at(i, k), at(i + 1, k), at(i + 1, k1)], -1), np.stack([at(i, k), at(i + 1, k1), at(i, k1)], -1)]
        back_centre = 1 + rings * sections
        rim = back_centre + 1 + k
        rim1 = back_centre + 1 + k1
        side = [np.stack([at(rings - 1, k), rim, rim1], -1), np.stack([at(rings - 1, k), rim1, at(rings - 1, k1)], -1)]
        back = [np.stack([np.full(sections, back_centre), rim1, rim], -1)]
        n_cap = sum(len(f) for f in cap)
        n_side = sum(len(f) for f in side)
        faces = np.concatenate(cap + side + back)
        corners = vertices[faces]
        face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        face_n /= np.linalg.norm(face_n, axis=-1, keepdims=True)
        normals = np.broadcast_to(face_n[:, None, :], corners.shape).copy()
        normals[:n_cap] = (corners[:n_cap] - [0.0, 0.0, c]) / r  # the sphere's own normals
        radial = corners[n_cap:n_cap + n_side] * [1.0, 1.0, 0.0]
        normals[n_cap:n_cap + n_side] = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
        positions = corners.reshape(-1, 3)
        return trimesh.Trimesh(positions, np.arange(len(positions)).reshape(-1, 3), process=False,
                               vertex_normals=normals.reshape(-1, 3),
                               visual=trimesh.visual.TextureVisuals(uv=positions[:, :2]))

    def entries(self) -> dict[str, Any]:
        """The ``mi.load_dict`` entry of the glass: the mesh with a smooth ``dielectric`` (air outside).

        Render it with the focal-stack sensor's ``lens="none"`` and a path integrator of
        ``max_depth >= 3`` (two refractions; 8 leaves room for internal reflections).
        """

        bsdf = {"type": "dielectric", "int_ior": self.ior, "ext_ior": 1.0}
        return {"real_lens": mitsuba_mesh("real_lens", self.mesh(), bsdf)}
