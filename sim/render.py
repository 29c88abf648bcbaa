"""The Mitsuba 3 renderer: the only module that imports mitsuba or drjit.

A scene is built once per sequence (mesh, albedo texture, camera, light); per frame only the
camera and the co-located spotlight move (`params.update()`, kernels are reused). RGB comes from
`mi.render`; depth comes from casting one ray per pixel centre ourselves, because Mitsuba's depth
AOV is ray length at jittered sample positions (measured here), and the format wants z-depth at the
pixel centre.

Besides the textured wall a scene may hold Parts (the optional fluid pool and bubbles,
sim/fluid.py): each its own Mitsuba shape with its own BSDF (its own emission under flat light),
shaded by the same integrator and hit by the same depth casts, so depth is the first surface of
any of them.

Lighting modes: "spot", a spotlight at the camera looking along the optical axis, shading the
diffuse (optionally wet) mucosa; "flat", the wall emits its own albedo and nothing else lights
it, so a surface point looks the same from every viewpoint.

Camera models (docs/optics.md). A pinhole renders through Mitsuba's perspective sensor and
``mi.render`` (the pinned path, byte for byte). Any other lens (``lens=``, endosim.lens) has no
Mitsuba sensor: every pixel's rays come from the lens's exact back-projection, and RGB and
depth go through one ray-and-shading path here, :meth:`Renderer._trace` (rays built in the kernel
from the pose) and :meth:`Renderer._shade` (the radiance at the first hit). ``_shade`` is the
direct integrator without its shadow ray: the spot sits at the pinhole, so every visible point
is lit, and the light's sample and the BSDF's eval are Mitsuba's own. Depth from that path is
range along the pixel's ray (``depth_kind`` "range"), since rays beyond 90 degrees off the axis
have no positive z.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

from endosim import EndosimError, config, interrupts, lens as lenses
from endosim.config import LightConfig, RenderConfig
from sim import camera, llvm

__all__ = ["variant", "versions", "MeshData", "Part", "smooth_normals", "MeshScene", "DepthRenderer", "Renderer"]


def _has_cuda() -> bool:
    return os.path.exists("/dev/nvidiactl") or os.path.exists("/dev/nvidia0")


@functools.cache
def variant() -> str:
    """Pick and set the Mitsuba variant once per process.

    ENDOSIM_VARIANT forces one. Otherwise cuda_ad_rgb when a GPU is there, llvm_ad_rgb when a
    libLLVM >= 16 is found (sim.llvm; drjit 1.5 aborts the whole process on the first render with
    14 or 15, so this must be decided before drjit ever compiles a kernel), else scalar_rgb with a
    one-line warning saying how to get the fast variant.
    """
    forced = os.environ.get("ENDOSIM_VARIANT")
    if forced:
        return _set_variant(forced)
    if _has_cuda():
        try:
            return _set_variant("cuda_ad_rgb")
        except Exception:   # noqa: BLE001  (no usable driver: fall through to the CPU)
            pass
    libllvm = llvm.usable_libllvm()
    if libllvm:
        os.environ["DRJIT_LIBLLVM_PATH"] = libllvm   # make drjit take this one, not an older one
        return _set_variant("llvm_ad_rgb")
    print("endosim: warning: libLLVM >= 16 not found, rendering with the ~20x slower scalar_rgb "
          f"variant; for the fast llvm_ad_rgb one run (as root): {llvm.FAST_LLVM_HINT}", file=sys.stderr)
    return _set_variant("scalar_rgb")


def _set_variant(name: str) -> str:
    interrupts.stage("mitsuba-import")
    import mitsuba as mi
    mi.set_variant(name)
    return name


def versions() -> dict:
    """Versions of the rendering stack, for meta.json."""
    import drjit as dr
    import mitsuba as mi
    return {"mitsuba": mi.__version__, "drjit": dr.__version__, "variant": variant()}


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh in world millimetres: vertices (V,3), faces (F,3), uv (V,2) in [0,1]."""
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray


@dataclass(frozen=True)
class Part:
    """A mesh component besides the textured wall (the fluid pool, bubbles: sim/fluid.py), of
    one colour: ``rgb`` the linear diffuse base under the spot (its emission under flat light,
    as the wall emits its albedo), with a GGX layer of ``specular`` strength and ``roughness``
    (0 strength: diffuse) at index of refraction ``ior``. Depth casts see it like the wall."""
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    rgb: tuple[float, float, float]
    specular: float = 0.0
    roughness: float = 0.1
    ior: float = 1.49


def smooth_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit vertex normals for smooth shading: area-weighted face normals,
    shared by vertices at the same position (so a texture seam shades without a crease).

    Computed here rather than by Mitsuba's recompute_vertex_normals(), whose parallel sum
    differs in the last bits from build to build and made spotlit images non-deterministic.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])   # length = 2 * area
    rows = np.ascontiguousarray(v).view(np.dtype((np.void, 3 * v.dtype.itemsize))).ravel()
    _, group = np.unique(rows, return_inverse=True)          # same position -> same group
    corners = group[f].ravel()
    acc = np.stack([np.bincount(corners, weights=np.repeat(face_n[:, k], 3), minlength=group.max() + 1)
                    for k in range(3)], axis=1)
    n = acc[group]
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)).astype(np.float32)


class MeshScene:
    """What both renderers share: a Mitsuba scene of one mesh, moved to OpenCV camera-to-world
    poses (4x4, mm), and exact depth through the pixel centres (`depth`, `depths`).
    Subclasses build the scene (`_finish`) after this constructor.

    ``lens`` (endosim.lens.Lens, default the pinhole of K): any other lens casts its own pixel
    rays (the module docstring), and ``depth_kind`` is then "range" instead of "z"."""

    def __init__(self, K: np.ndarray, width: int, height: int, *, two_sided: bool,
                 lens: "lenses.Lens | None" = None):
        variant()
        import mitsuba as mi
        self._mi = mi
        self.K, self.width, self.height = np.asarray(K, float), int(width), int(height)
        self._two_sided = bool(two_sided)
        self.lens = lens if lens is not None else lenses.Lens()
        # A pinhole keeps Mitsuba's sensor (and z-depth); any other lens casts its own rays.
        self._sensor = self.lens.is_pinhole
        self.depth_kind = "z" if self._sensor else "range"
        if not self._sensor and mi.variant().startswith("scalar"):
            raise EndosimError(f"camera model {self.lens.model} renders along its own rays, which needs a "
                               f"vectorised Mitsuba variant (llvm_ad_rgb or cuda_ad_rgb), not {mi.variant()}; "
                               f"for llvm run (as root): {llvm.FAST_LLVM_HINT}")
        self._pose = np.eye(4)

    def _finish(self, scene: dict) -> None:
        """Load the scene and prepare what per-frame calls reuse (movable keys, pixel rays)."""
        self.scene = self._mi.load_dict(scene)
        self.params = self._mi.traverse(self.scene)
        self._movable = [k for k in ("camera.to_world", "spot.to_world") if k in self.params]
        self._set_pixel_rays()

    def _set_pixel_rays(self) -> None:
        mi = self._mi
        width, height = self.width, self.height
        if self._sensor:
            # Pixel-centre rays in the camera frame: unit directions and the z of each unit vector.
            self._pixel_rays = camera.pixel_rays(self.K, width, height).reshape(-1, 3)
            norm = np.linalg.norm(self._pixel_rays, axis=1, keepdims=True)
            self._unit_dirs = self._pixel_rays / norm
            self._z_per_length = 1.0 / norm[:, 0]
        else:
            # The lens's own unit rays; depth is range along them. A pixel without a ray (beyond
            # the lens's fold) casts along the axis and is set to 0 afterwards.
            self._unit_dirs, self._has_ray = self._lens_rays(lenses.pixel_centres((width, height)).reshape(-1, 2))
            self._z_per_length = np.where(self._has_ray, 1.0, 0.0)
        if not mi.variant().startswith("scalar"):   # the same directions, kept on the drjit side
            self._dirs_dr = self._to_dr(self._unit_dirs)
        self._sample_dirs = {}                 # spp -> the RGB path's sub-pixel rays, made on first use

    def _to_dr(self, dirs: np.ndarray):
        mi = self._mi
        return mi.Vector3f(*[mi.Float(np.ascontiguousarray(dirs[:, k], np.float32)) for k in range(3)])

    def _lens_rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) unit camera-frame rays of the lens at pixel coordinates uv (N, 2), and (N,)
        whether the lens has a ray there (where not, the ray is +z)."""
        d = lenses.unproject_pixels(uv, self.K, self.lens)
        ok = np.isfinite(d).all(axis=1)
        d[~ok] = [0.0, 0.0, 1.0]
        return d, ok

    def _make_mesh(self, vertices: np.ndarray, faces: np.ndarray, surface: dict, uv: np.ndarray | None = None,
                   name: str = "wall"):
        """A Mitsuba mesh; with ``uv`` also texture coordinates and smooth normals for shading
        (depth needs neither: the hit's facing uses the face normal)."""
        mi = self._mi
        shading = uv is not None
        props = mi.Properties()
        for key, value in surface.items():
            props[key] = mi.load_dict(value)
        m = mi.Mesh(name, len(vertices), len(faces), props=props,
                    has_vertex_normals=shading, has_vertex_texcoords=shading)
        p = mi.traverse(m)
        buffers = [("vertex_positions", np.asarray(vertices, np.float32)),
                   ("faces", np.asarray(faces, np.uint32))]
        if shading:
            buffers += [("vertex_texcoords", np.asarray(uv, np.float32)),
                        ("vertex_normals", smooth_normals(vertices, faces))]
        # buffer types differ between variants (llvm: Float, scalar: ArrayXf): ask the mesh
        for key, data in buffers:
            p[key] = type(p[key])(data.ravel())
        p.update()
        return m

    def set_pose(self, pose_world_cam: np.ndarray) -> None:
        """Move the camera (and the spotlight with it) to an OpenCV camera-to-world pose."""
        self._pose = np.asarray(pose_world_cam, float).copy()
        to_world = self._mi.ScalarTransform4f(camera.opencv_to_mitsuba(self._pose))
        for key in self._movable:
            self.params[key] = to_world
        self.params.update()

    def depth(self, pose_world_cam: np.ndarray) -> np.ndarray:
        """(H, W) float32 depth (mm) of the surface through each pixel centre, 0 = no surface:
        z-depth for a pinhole, range along the pixel's ray for any other lens (``depth_kind``)."""
        return self.depths(np.asarray(pose_world_cam, float)[None])[0]

    def depths(self, poses_world_cam: np.ndarray, normals: bool = False):
        """(K, H, W) depth of K poses (K, 4, 4) in one ray cast (z-depth, or range: ``depth_kind``).

        Casting several frames at once, after their RGB images, is ~2x faster per frame than
        alternating render and depth kernels (they evict each other's caches); building the
        rays inside the kernel halves it again. A ray that meets
        a back face (the outside of the wall) has no valid surface either, so it is 0 too.

        ``normals``: also return, from the same hits, the (K, H, W, 3) float32 unit normal of the
        triangle hit through each pixel centre (the geometric face normal: the surface the depth
        measures), in the OpenCV camera frame, facing the camera; 0 where depth is 0.
        """
        interrupts.stage("depth-cast")
        poses = np.asarray(poses_world_cam, float)
        R, origin = poses[:, :3, :3], poses[:, :3, 3]
        n = len(self._unit_dirs)
        if self._mi.variant().startswith("scalar"):
            hits = self._cast(np.repeat(origin, n, axis=0),
                              (self._unit_dirs @ R.transpose(0, 2, 1)).reshape(-1, 3), normals)
        else:
            hits = self._cast_frames(poses, normals)
        t, face = hits if normals else (hits, None)
        z = t.reshape(len(poses), n) * self._z_per_length
        face = None if face is None else face.reshape(len(poses), n, 3)
        # A pixel centre exactly on an edge shared by two triangles can slip between them in
        # float32 (Embree is not watertight). Re-cast those (and any other miss) 1e-3 px away:
        # a true miss stays 0, and the z error is 1e-3 px times the depth slope.
        # Two nudges in perpendicular directions, since one could run along the edge.
        for du, dv in ((1e-3, -0.6e-3), (0.6e-3, 1e-3)):
            k, i = np.nonzero((z == 0) & (self._z_per_length > 0))
            if not len(i):
                break
            unit, per_length = self._nudged_rays(i, du, dv)
            dirs = (R[k] @ unit[:, :, None])[:, :, 0]
            hits = self._cast(origin[k], dirs, normals)
            if normals:
                hits, face[k, i] = hits
            z[k, i] = hits * per_length
        z = z.astype(np.float32).reshape(len(poses), self.height, self.width)
        if not normals:
            return z
        face = np.einsum("kni,kij->knj", face, R)          # world to camera: R^T n
        face /= np.maximum(np.linalg.norm(face, axis=-1, keepdims=True), 1e-30)
        face = np.where(z.reshape(len(poses), n, 1) > 0, face, 0.0)
        return z, face.astype(np.float32).reshape(len(poses), self.height, self.width, 3)

    def _nudged_rays(self, i: np.ndarray, du: float, dv: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays of pixels i (flat indices) moved by (du, dv) px, and depth per unit length."""
        if self._sensor:
            nudged = self._pixel_rays[i] + [du / self.K[0, 0], dv / self.K[1, 1], 0.0]
            length = np.linalg.norm(nudged, axis=1)
            return nudged / length[:, None], 1.0 / length
        uv = np.stack([i % self.width + du, i // self.width + dv], axis=1).astype(np.float64)
        dirs, ok = self._lens_rays(uv)
        return dirs, ok.astype(np.float64)

    def _cast_frames(self, poses: np.ndarray, normals: bool = False):
        """(K * N,) like _cast for every pixel ray of K poses (rays made by _trace)."""
        ray, si = self._trace(poses, self._dirs_dr, len(self._unit_dirs))
        return self._hits(si, ray, normals)

    def _hits(self, si, ray, normals: bool):
        """(M,) distance to each counted hit, 0 otherwise (validity, facing and distance in one
        kernel); with ``normals`` also the (M, 3) world face normals turned against the ray (a
        two-sided scene counts back faces too), 0 for a miss."""
        import drjit as dr
        hit = self._counts(si, ray)
        if not normals:
            return np.asarray(dr.select(hit, si.t, 0.0), dtype=np.float64)
        t = dr.select(hit, si.t, 0.0)
        n = dr.select(hit, dr.select(dr.dot(si.n, ray.d) < 0, si.n, -si.n), 0.0)
        dr.eval(t, n)
        return (np.asarray(t, dtype=np.float64),
                np.stack([np.asarray(n[k], dtype=np.float64) for k in range(3)], axis=1))

    def _trace(self, poses: np.ndarray, dirs_dr, n_rays: int, flags=None):
        """(ray, si) of the camera-frame unit rays ``dirs_dr`` (N of them per pose) from each of the
        poses (K, 4, 4), turned to the world inside one drjit kernel from the 12 numbers of each pose
        (no per-ray arrays cross from numpy): the one place world rays are made."""
        mi = self._mi
        import drjit as dr
        n = n_rays
        idx = dr.arange(mi.UInt32, len(poses) * n)
        frame, pixel = idx // n, idx % n
        rows = mi.Float(np.ascontiguousarray(poses[:, :3, :4], np.float32).ravel())   # K x 12
        m = [dr.gather(mi.Float, rows, frame * 12 + j) for j in range(12)]
        d = dr.gather(mi.Vector3f, dirs_dr, pixel)
        ray = mi.Ray3f(mi.Point3f(m[3], m[7], m[11]),
                       mi.Vector3f(m[0] * d.x + m[1] * d.y + m[2] * d.z,
                                   m[4] * d.x + m[5] * d.y + m[6] * d.z,
                                   m[8] * d.x + m[9] * d.y + m[10] * d.z))
        si = self.scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal if flags is None else flags,
                                      coherent=True)
        return ray, si

    def _counts(self, si, ray):
        """Mask of the hits that count: valid and front-facing (or any side when two-sided)."""
        import drjit as dr
        return si.is_valid() if self._two_sided else si.is_valid() & (dr.dot(si.n, ray.d) < 0)

    def _cast(self, origins: np.ndarray, dirs: np.ndarray, normals: bool = False):
        """(M,) distance along unit world rays to the first front-facing hit; 0 = miss or back face
        (with ``normals`` also the (M, 3) world face normals, as _hits)."""
        mi = self._mi
        if mi.variant().startswith("scalar"):
            hits = [self._hit_scalar(o, d, normals) for o, d in zip(origins, dirs)]
            if normals:
                return (np.array([h[0] for h in hits], dtype=np.float64),
                        np.array([h[1] for h in hits], dtype=np.float64).reshape(-1, 3))
            return np.array(hits)

        def column(a, k):
            return mi.Float(np.ascontiguousarray(a[:, k], np.float32))
        ray = mi.Ray3f(mi.Point3f(*[column(origins, k) for k in range(3)]),
                       mi.Vector3f(*[column(dirs, k) for k in range(3)]))
        si = self.scene.ray_intersect(ray, ray_flags=mi.RayFlags.Minimal, coherent=True)
        return self._hits(si, ray, normals)

    def _hit_scalar(self, o, d, normals: bool = False):
        si = self.scene.ray_intersect(self._mi.Ray3f(o, d))
        n = np.asarray(si.n, dtype=np.float64)
        ok = si.is_valid() and (self._two_sided or float(np.dot(n, d)) < 0)
        t = float(si.t) if ok else 0.0
        if not normals:
            return t
        return t, (n if float(np.dot(n, d)) < 0 else -n) if ok else np.zeros(3)


def _part_surface(part: Part, mode: str) -> dict:
    """A Part's Mitsuba surface: under flat light it emits its colour (the wall's rule), under
    the spot a diffuse base with an optional GGX layer (the wall's wet layer, own values)."""
    colour = {"type": "rgb", "value": [float(c) for c in part.rgb]}
    if mode == "flat":
        return {"bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
                "emitter": {"type": "area", "radiance": colour}}
    if part.specular <= 0:
        return {"bsdf": {"type": "diffuse", "reflectance": colour}}
    return {"bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": float(part.roughness),
                     "int_ior": float(part.ior), "diffuse_reflectance": colour,
                     "specular_reflectance": {"type": "rgb", "value": float(part.specular)}}}


class DepthRenderer(MeshScene):
    """Only casts z-depth (`depth`, `depths`; no `rgb`) from a bare mesh (vertices (V, 3) world
    mm, faces (F, 3)) through the pixel centres of any pinhole K (fx != fy, off-centre cx, cy) or
    of ``lens``: the rays come from `camera.pixel_rays(K, ...)` or the lens, no Mitsuba sensor is
    involved, so the centred square-pixel rule of `Renderer` is not needed.

    `two_sided`: count hits on back faces too. A reconstructed mesh's winding is arbitrary,
    while the generator's closed stomach faces the lumen (a back-face hit means "outside").
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int,
                 *, two_sided: bool = False, lens: "lenses.Lens | None" = None):
        super().__init__(K, width, height, two_sided=two_sided, lens=lens)
        self._finish({"type": "scene", "wall": self._make_mesh(vertices, faces, {})})


class Renderer(MeshScene):
    """One shaded scene, many viewpoints: `rgb` and `depth` of each pose (through ``lens``'s own
    rays when it is not the pinhole of K: see MeshScene). ``parts``: more components (Part),
    each its own Mitsuba shape with its own BSDF, shaded, lit and ray-cast as the wall is."""

    def __init__(self, mesh: MeshData, albedo: np.ndarray, K: np.ndarray, width: int, height: int,
                 light: LightConfig, render: RenderConfig, lens: "lenses.Lens | None" = None,
                 parts: tuple[Part, ...] = ()):
        super().__init__(K, width, height, two_sided=False, lens=lens)
        self.spp, self.sampler = render.spp, render.sampler
        mi = self._mi
        fov_x = np.degrees(2 * np.arctan(0.5 * width / self.K[0, 0]))
        if self._sensor and not np.isclose(self.K[0, 0], self.K[1, 1]) or not np.allclose(
                self.K[:2, 2], [(width - 1) / 2, (height - 1) / 2]):
            raise ValueError("Renderer needs a centred pinhole with square pixels (see sim.camera)")

        texture = {"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(albedo, dtype=np.float32)),
                   "raw": True, "filter_type": "bilinear", "wrap_mode": "repeat"}
        if light.mode == "flat":
            surface = {"bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
                       "emitter": {"type": "area", "radiance": texture}}
            integrator = {"type": "path", "max_depth": 1}   # only directly seen emission
        else:
            diffuse = {"type": "diffuse", "reflectance": texture}
            if render.specular > 0:
                bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": render.roughness,
                        "diffuse_reflectance": texture,
                        "specular_reflectance": {"type": "rgb", "value": render.specular}}
            else:
                bsdf = diffuse
            surface = {"bsdf": bsdf}
            # A delta light can only be reached by emitter sampling: BSDF samples would be wasted.
            integrator = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}

        mesh_obj = self._make_mesh(mesh.vertices, mesh.faces, surface, uv=mesh.uv)
        identity = mi.ScalarTransform4f()
        self._flat = light.mode == "flat"
        scene = {"type": "scene", "integrator": integrator, "wall": mesh_obj}
        for part in parts:
            if part.name in scene:
                raise ValueError(f"Renderer: part name {part.name!r} is taken")
            scene[part.name] = self._make_mesh(part.vertices, part.faces, _part_surface(part, light.mode),
                                               uv=np.zeros((len(part.vertices), 2)), name=part.name)
        if self._sensor:
            scene["camera"] = {
                "type": "perspective", "fov": float(fov_x), "fov_axis": "x",
                "near_clip": 0.05, "far_clip": 1e5, "to_world": identity,
                "film": {"type": "hdrfilm", "width": width, "height": height,
                         "pixel_format": "rgb", "rfilter": {"type": "box"}},
                "sampler": {"type": render.sampler, "sample_count": render.spp},
            }
        if light.mode == "spot":
            scene["spot"] = {"type": "spot", "intensity": {"type": "rgb", "value": light.intensity},
                             "cutoff_angle": light.cutoff_deg, "beam_width": light.beam_width_deg,
                             "to_world": identity}
        self._finish(scene)

    @staticmethod
    def depth_only(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int,
                   *, two_sided: bool = False, lens: "lenses.Lens | None" = None) -> DepthRenderer:
        """The depth-only renderer of a bare mesh (see DepthRenderer)."""
        return DepthRenderer(vertices, faces, K, width, height, two_sided=two_sided, lens=lens)

    def rgb(self, seed: int, spp: int | None = None) -> np.ndarray:
        """(H, W, 3) float32 linear radiance at the current pose; same seed, same image."""
        interrupts.stage("mitsuba-render")
        if not self._sensor:
            return self._rgb_along_rays(spp or self.spp)
        # a count the sampler takes as given (Mitsuba would round it up with a warning)
        spp = config.sampler_count(self.sampler, spp or self.spp)
        img = self._mi.render(self.scene, seed=int(seed) & 0xFFFFFFFF, spp=spp)
        return np.asarray(img, dtype=np.float32)

    def _rgb_along_rays(self, spp: int) -> np.ndarray:
        """(H, W, 3) the box-filtered radiance of ``spp`` rays per pixel through the lens, at
        sub-pixel positions stratified on an nx x ny grid (nx = floor(sqrt(spp)), ny = ceil(spp
        / nx): the grid of Mitsuba's multijitter sampler, so every count it takes fills the
        pixel evenly) with a fixed jitter, whatever [render] sampler says. The light is a delta
        and there is no shadow ray, so nothing else is random: the image does not depend on the
        seed, and the sample positions are fixed per renderer."""
        n = self.width * self.height
        dirs, has_ray = self._sub_pixel_rays(spp)
        radiance = self._shade(*self._trace(self._pose[None], dirs, n * spp, self._mi.RayFlags.All))
        radiance = radiance.reshape(spp, n, 3)
        img = np.where(has_ray.reshape(spp, n, 1), radiance, 0.0).mean(axis=0)
        return img.reshape(self.height, self.width, 3).astype(np.float32)

    def _sub_pixel_rays(self, spp: int):
        if spp not in self._sample_dirs:
            nx = max(1, math.isqrt(spp))
            grid = np.array([nx, -(-spp // nx)])
            cells = np.stack(np.meshgrid(np.arange(grid[0]), np.arange(grid[1])), -1).reshape(-1, 2)[:spp]
            rng = np.random.default_rng(0)
            jitter = (cells[:, None, :] + rng.random((spp, self.width * self.height, 2))) / grid - 0.5
            uv = lenses.pixel_centres((self.width, self.height)).reshape(1, -1, 2) + jitter
            dirs, ok = self._lens_rays(uv.reshape(-1, 2))
            self._sample_dirs[spp] = (self._to_dr(dirs), ok)
        return self._sample_dirs[spp]

    def _shade(self, ray, si) -> np.ndarray:
        """(N, 3) radiance towards the camera at the first hit of each traced ray (0 for a miss
        or a back face): the wall's own emission (flat), or the spot's direct light through the
        surface's BSDF (spot) without a shadow ray, as the light is at the ray's origin."""
        mi = self._mi
        import drjit as dr
        hit = self._counts(si, ray)
        if self._flat:
            value = si.emitter(self.scene, hit).eval(si, hit)
        else:
            spot = self.scene.emitters()[0]
            ds, light = spot.sample_direction(si, mi.Point2f(0.5, 0.5), hit)
            bsdf = si.bsdf(ray)
            value = bsdf.eval(mi.BSDFContext(), si, si.to_local(ds.d), hit) * light
        value = dr.select(hit, value, 0.0)
        return np.stack([np.asarray(value[k], dtype=np.float64) for k in range(3)], axis=1)
