"""Batched ray-cast cameras in pure JAX.

Every pixel of every named MJCF camera casts one ray; intersections with all drawn geoms are
computed analytically per geom type (plane, sphere, capsule, ellipsoid, cylinder, box) in the
geom's frame, with the same conventions as C `mujoco.mj_ray` (planes are one-sided, geoms with
alpha 0 or outside the drawn groups are skipped). The nearest hit gives the geom id and depth; a
Lambert term from a headlight and a top light on the geom's model colour gives RGB.

Images are row-major with row 0 at the top (what a person sees), 84x84 by default. Depth is the
distance along the camera's optical axis (metres), as a z-buffer would give; 0 where nothing is hit.
`Renderer.render` acts on one environment and works inside `jit` and `vmap`.
"""

import dataclasses
import pathlib

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

_INF = 1e10
_MIN = 1e-12


class _G:
    """Geom type ids as plain ints (pybind enums do not compare equal to numpy ints)."""

    mjGEOM_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
    mjGEOM_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
    mjGEOM_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    mjGEOM_ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    mjGEOM_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
    mjGEOM_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)


_SUPPORTED = (
    _G.mjGEOM_PLANE,
    _G.mjGEOM_SPHERE,
    _G.mjGEOM_CAPSULE,
    _G.mjGEOM_ELLIPSOID,
    _G.mjGEOM_CYLINDER,
    _G.mjGEOM_BOX,
)
_BACKGROUND = (0.62, 0.68, 0.75)


@struct.dataclass
class Image:
    """One camera's output for one environment.

    Attributes:
      rgb: (H, W, 3) uint8 colour.
      depth: (H, W) float32 distance along the optical axis (m); 0 where no geom is hit.
      geom_id: (H, W) int32 id of the geom seen at each pixel; -1 where no geom is hit.
    """

    rgb: jax.Array
    depth: jax.Array
    geom_id: jax.Array


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """What to draw.

    Attributes:
      height: image rows.
      width: image columns.
      geomgroup: geom groups that are drawn (MuJoCo's viewer default: 0, 1, 2).
      ambient: ambient light on every surface.
      headlight: diffuse strength of a light at the camera, pointing along the view.
      toplight: diffuse strength of a light straight from above.
      cache_static: for cameras fixed to the world, intersect the geoms fixed to the world once
        (at construction, from the model's pose) and per render only the moving ones.
    """

    height: int = 84
    width: int = 84
    geomgroup: tuple[int, ...] = (0, 1, 2)
    ambient: float = 0.35
    headlight: float = 0.45
    toplight: float = 0.35
    cache_static: bool = True


def camera_rays(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """(H*W, 3) unit ray directions in the camera frame (MuJoCo: looks along -z, +y up).

    Pixel (r, c) passes through the centre of that pixel; row 0 is the top of the image.
    """
    focal = 0.5 * height / np.tan(0.5 * np.deg2rad(fovy_deg))
    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    x = (cols + 0.5 - 0.5 * width) / focal
    y = -(rows + 0.5 - 0.5 * height) / focal
    dirs = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(-1, 3)
    return dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def geom_rgba(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom, 4) colour of every geom: its material's where it has one, else its own rgba."""
    if model.nmat == 0:
        return np.array(model.geom_rgba)
    has_mat = (model.geom_matid >= 0)[:, None]
    return np.where(has_mat, model.mat_rgba[np.maximum(model.geom_matid, 0)], model.geom_rgba)


def drawn_geoms(model: mujoco.MjModel, geomgroup: tuple[int, ...]) -> np.ndarray:
    """Ids of the geoms a camera draws: in `geomgroup` and not fully transparent.

    Raises:
      ValueError: a drawn geom is a mesh or height field (not supported by this renderer).
    """
    rgba = geom_rgba(model)
    keep = np.isin(model.geom_group, geomgroup) & (rgba[:, 3] > 0)
    ids = np.nonzero(keep)[0]
    bad = [i for i in ids if int(model.geom_type[i]) not in _SUPPORTED]
    if bad:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or f"#{i}" for i in bad]
        raise ValueError(
            f"the renderer draws only primitive geoms; these drawn geoms are meshes or height "
            f"fields: {names}. Replace them with primitives or move them out of geomgroup "
            f"{geomgroup}."
        )
    return ids.astype(np.int32)


def _safe_inv(x):
    return 1.0 / jnp.where(jnp.abs(x) < _MIN, jnp.where(x < 0, -_MIN, _MIN), x)


def _quadratic_near(a, b, c):
    """Smallest non-negative root of a t^2 + 2 b t + c = 0, else _INF."""
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    inv_a = _safe_inv(a)
    t0 = (-b - sq) * inv_a
    t1 = (-b + sq) * inv_a
    t = jnp.where(t0 >= 0, t0, t1)
    return jnp.where((disc >= 0) & (t >= 0) & (a > _MIN), t, _INF)


def _hit_plane(o, d, size):
    # One-sided: only rays travelling down onto the plane from above (C ray_plane).
    t = -o[..., 2] * _safe_inv(d[..., 2])
    p = o + t[..., None] * d
    inside_x = (size[..., 0] <= 0) | (jnp.abs(p[..., 0]) <= size[..., 0])
    inside_y = (size[..., 1] <= 0) | (jnp.abs(p[..., 1]) <= size[..., 1])
    ok = (d[..., 2] < -_MIN) & (t >= 0) & inside_x & inside_y
    return jnp.where(ok, t, _INF)


def _hit_sphere(o, d, size):
    r = size[..., 0]
    b = jnp.sum(o * d, axis=-1)
    c = jnp.sum(o * o, axis=-1) - r * r
    return _quadratic_near(jnp.ones_like(b), b, c)


def _hit_ellipsoid(o, d, size):
    s_inv = 1.0 / size
    os_, ds = o * s_inv, d * s_inv
    a = jnp.sum(ds * ds, axis=-1)
    b = jnp.sum(os_ * ds, axis=-1)
    c = jnp.sum(os_ * os_, axis=-1) - 1.0
    return _quadratic_near(a, b, c)


def _hit_side(o, d, r, h):
    """Infinite cylinder of radius r about z, restricted to |z| <= h."""
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - r * r
    t = _quadratic_near(a, b, c)
    z = o[..., 2] + t * d[..., 2]
    return jnp.where(jnp.abs(z) <= h, t, _INF)


def _hit_capsule(o, d, size):
    r, h = size[..., 0], size[..., 1]
    t = _hit_side(o, d, r, h)
    for sign in (-1.0, 1.0):
        oc = o.at[..., 2].add(-sign * h)
        b = jnp.sum(oc * d, axis=-1)
        c = jnp.sum(oc * oc, axis=-1) - r * r
        t = jnp.minimum(t, _quadratic_near(jnp.ones_like(b), b, c))
    return t


def _hit_cylinder(o, d, size):
    r, h = size[..., 0], size[..., 1]
    t = _hit_side(o, d, r, h)
    inv_dz = _safe_inv(d[..., 2])
    for sign in (-1.0, 1.0):
        tc = (sign * h - o[..., 2]) * inv_dz
        x = o[..., 0] + tc * d[..., 0]
        y = o[..., 1] + tc * d[..., 1]
        ok = (tc >= 0) & (x * x + y * y <= r * r)
        t = jnp.minimum(t, jnp.where(ok, tc, _INF))
    return t


def _hit_box(o, d, size):
    inv = _safe_inv(d)
    t1 = (-size - o) * inv
    t2 = (size - o) * inv
    t_near = jnp.max(jnp.minimum(t1, t2), axis=-1)
    t_far = jnp.min(jnp.maximum(t1, t2), axis=-1)
    # A ray starting inside the box hits its far side (C mj_ray does the same).
    t = jnp.where(t_near >= 0, t_near, t_far)
    return jnp.where((t_far >= jnp.maximum(t_near, 0.0)), t, _INF)


_HIT = {
    _G.mjGEOM_PLANE: _hit_plane,
    _G.mjGEOM_SPHERE: _hit_sphere,
    _G.mjGEOM_CAPSULE: _hit_capsule,
    _G.mjGEOM_ELLIPSOID: _hit_ellipsoid,
    _G.mjGEOM_CYLINDER: _hit_cylinder,
    _G.mjGEOM_BOX: _hit_box,
}


def _local_normal(gtype, p, size):
    """Outward surface normal in the geom frame at local hit point p, for every geom type."""
    r = size[0]
    h = size[1]
    n_plane = jnp.array([0.0, 0.0, 1.0])
    n_sphere = p
    n_capsule = p - jnp.array([0.0, 0.0, jnp.clip(p[2], -h, h)])
    n_ellipsoid = p / (size * size)
    on_cap = jnp.abs(p[2]) > h - 1e-6 * (1.0 + h)
    side = jnp.array([p[0], p[1], 0.0])
    n_cylinder = jnp.where(
        on_cap & (p[0] ** 2 + p[1] ** 2 < (r * 0.999) ** 2),
        jnp.array([0.0, 0.0, jnp.sign(p[2])]),
        side,
    )
    axis = jnp.argmax(jnp.abs(p) / jnp.maximum(size, _MIN))
    n_box = jax.nn.one_hot(axis, 3) * jnp.sign(p[axis])
    n = jnp.select(
        [
            gtype == _G.mjGEOM_PLANE,
            gtype == _G.mjGEOM_SPHERE,
            gtype == _G.mjGEOM_CAPSULE,
            gtype == _G.mjGEOM_ELLIPSOID,
            gtype == _G.mjGEOM_CYLINDER,
        ],
        [n_plane, n_sphere, n_capsule, n_ellipsoid, n_cylinder],
        n_box,
    )
    return n / jnp.maximum(jnp.linalg.norm(n), _MIN)


def _min_argmin(t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Row-wise (min, argmin) of (R, G) in ONE variadic reduction (ties: lowest index).

    A single pass lets XLA fuse the ray-geom intersection into the reduction, so (R, G) is never
    written to memory; min and argmin as two reductions may each recompute or materialise it.
    """
    idx = jax.lax.broadcasted_iota(jnp.int32, t.shape, 1)

    def pick(a, b):
        (ta, ia), (tb, ib) = a, b
        take_a = (ta < tb) | ((ta == tb) & (ia < ib))
        return jnp.where(take_a, ta, tb), jnp.where(take_a, ia, ib)

    init = (jnp.array(jnp.inf, t.dtype), jnp.array(t.shape[1], jnp.int32))
    return jax.lax.reduce((t, idx), init, pick, (1,))


def _rotate_rays(dirs: jax.Array, mat: jax.Array) -> jax.Array:
    """(R, 3) world directions -> (R, G, 3) in each geom's frame: R_g^T d.

    Written as broadcasted multiply-adds rather than an einsum so that XLA fuses it into the
    intersection and the min-reduction over geoms instead of materialising (R, G, 3) on the GPU.
    """
    return (
        dirs[:, None, 0, None] * mat[None, :, 0, :]
        + dirs[:, None, 1, None] * mat[None, :, 1, :]
        + dirs[:, None, 2, None] * mat[None, :, 2, :]
    )


def _cast(groups, geom_xpos, geom_xmat, origin, dirs, best_t, best_g):
    """Nearest hit (t, geom id) of rays from `origin` along `dirs` (R, 3) over `groups`, starting
    from the hits `best_t`, `best_g` (R,) found so far (_INF / -1: none)."""
    for gtype, sel, size in groups:
        pos = geom_xpos[sel]  # (G, 3)
        mat = geom_xmat[sel].reshape(-1, 3, 3)  # (G, 3, 3), local -> world
        o_loc = jnp.einsum("gkj,gk->gj", mat, origin[None] - pos)  # (G, 3)
        d_loc = _rotate_rays(dirs, mat)  # (R, G, 3)
        t = _HIT[gtype](o_loc[None], d_loc, size[None])  # (R, G)
        tk, k = _min_argmin(t)
        closer = tk < best_t
        best_t = jnp.where(closer, tk, best_t)
        best_g = jnp.where(closer, jnp.asarray(sel)[k], best_g)
    return best_t, best_g


def static_geoms(model: mujoco.MjModel, ids: np.ndarray) -> np.ndarray:
    """Mask over `ids`: geoms whose body is welded to the world (no joint above it, not mocap)."""
    body = model.geom_bodyid[ids]
    return (model.body_weldid[body] == 0) & (model.body_mocapid[body] < 0)


class Renderer:
    """Ray-cast renderer for a fixed set of cameras of one compiled model.

    Everything static (which geoms are drawn, their types, sizes, colours, the rays of each camera)
    is resolved once here; `render(data)` reads only geom and camera poses from `data`. For a
    camera fixed to the world, the hits on the geoms fixed to the world (floor, table, robot
    mount) never change, so they are cast once here and each render casts only the moving geoms
    (`RenderConfig.cache_static`).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: tuple[str, ...],
        config: RenderConfig | None = None,
    ):
        self.config = config or RenderConfig()
        cfg = self.config
        self.cameras = tuple(cameras)
        self.camera_ids = []
        for name in self.cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cid < 0:
                known = [model.camera(i).name for i in range(model.ncam)]
                raise ValueError(f"scene has no camera '{name}'; cameras: {known}")
            self.camera_ids.append(cid)
        self._rays = [
            jnp.asarray(
                camera_rays(float(model.cam_fovy[c]), cfg.height, cfg.width), dtype=jnp.float32
            )
            for c in self.camera_ids
        ]
        ids = drawn_geoms(model, cfg.geomgroup)
        self.geom_ids = ids
        static = static_geoms(model, ids)
        # Geoms grouped by type: the per-type intersection runs over (rays, geoms of that type).
        self._groups = self._by_type(model, ids)
        self._moving_groups = self._by_type(model, ids[~static])
        rgba = geom_rgba(model)
        self._rgb = jnp.asarray(rgba[:, :3], jnp.float32)
        self._type = jnp.asarray(model.geom_type, jnp.int32)
        self._size = jnp.asarray(model.geom_size, jnp.float32)
        # Hits on the static geoms, per world-fixed camera, from the model's own pose.
        self._static_hits = {}
        fixed_cams = [
            c for c in self.camera_ids
            if model.cam_mode[c] == mujoco.mjtCamLight.mjCAMLIGHT_FIXED
            and model.body_weldid[model.cam_bodyid[c]] == 0
        ]  # fmt: skip
        if cfg.cache_static and static.any() and fixed_cams:
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)  # kinematics and camera poses
            static_groups = self._by_type(model, ids[static])
            cast = jax.jit(lambda p, m, o, d: _cast(static_groups, p, m, o, d, *self._no_hit(d)))
            for c, rays in zip(self.camera_ids, self._rays, strict=True):
                if c in fixed_cams:
                    dirs = rays @ jnp.asarray(data.cam_xmat[c].reshape(3, 3).T, jnp.float32)
                    t, g = cast(
                        jnp.asarray(data.geom_xpos, jnp.float32),
                        jnp.asarray(data.geom_xmat, jnp.float32),
                        jnp.asarray(data.cam_xpos[c], jnp.float32),
                        dirs,
                    )
                    self._static_hits[c] = (np.asarray(t), np.asarray(g))

    @staticmethod
    def _by_type(model, ids):
        return [
            (gtype, sel, jnp.asarray(model.geom_size[sel], jnp.float32))
            for gtype in _SUPPORTED
            if len(sel := ids[model.geom_type[ids] == gtype])
        ]

    @staticmethod
    def _no_hit(dirs):
        return jnp.full(dirs.shape[:1], _INF), jnp.full(dirs.shape[:1], -1, jnp.int32)

    def cast(self, d: mjx.Data, origin: jax.Array, dirs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Nearest hit of rays from one world `origin` (3,) along unit `dirs` (R, 3), all geoms.

        Returns:
          dist: (R,) distance to the hit (m), -1 where nothing is hit.
          geom_id: (R,) geom id of the hit, -1 where nothing is hit.
        """
        t, g = _cast(self._groups, d.geom_xpos, d.geom_xmat, origin, dirs, *self._no_hit(dirs))
        return self._finish(t, g)

    @staticmethod
    def _finish(t, g):
        hit = t < _INF
        return jnp.where(hit, t, -1.0), jnp.where(hit, g, -1)

    def _shade(self, d, origin, dirs, dist, gid, cam_fwd):
        hit = gid >= 0
        g = jnp.maximum(gid, 0)
        pos = d.geom_xpos[g]
        mat = d.geom_xmat[g].reshape(-1, 3, 3)
        p_world = origin[None] + jnp.maximum(dist, 0.0)[:, None] * dirs
        p_loc = jnp.einsum("rkj,rk->rj", mat, p_world - pos)
        n_loc = jax.vmap(_local_normal)(self._type[g], p_loc, self._size[g])
        n = jnp.einsum("rjk,rk->rj", mat, n_loc)
        lam_head = jnp.abs(jnp.sum(n * cam_fwd[None], axis=-1))
        lam_top = jnp.maximum(n[:, 2], 0.0)
        c = self.config
        light = c.ambient + c.headlight * lam_head + c.toplight * lam_top
        rgb = jnp.clip(self._rgb[g] * light[:, None], 0.0, 1.0)
        rgb = jnp.where(hit[:, None], rgb, jnp.asarray(_BACKGROUND))
        return (rgb * 255.0 + 0.5).astype(jnp.uint8)

    def render(self, d: mjx.Data) -> dict[str, Image]:
        """Images of every camera for one environment; `d` needs current geom and camera poses."""
        cfg = self.config
        out = {}
        for name, cid, rays in zip(self.cameras, self.camera_ids, self._rays, strict=True):
            origin = d.cam_xpos[cid]
            rot = d.cam_xmat[cid].reshape(3, 3)
            dirs = rays @ rot.T
            if cid in self._static_hits:
                t0, g0 = (jnp.asarray(x) for x in self._static_hits[cid])
                t, g = _cast(self._moving_groups, d.geom_xpos, d.geom_xmat, origin, dirs, t0, g0)
                dist, gid = self._finish(t, g)
            else:
                dist, gid = self.cast(d, origin, dirs)
            cam_fwd = -rot[:, 2]
            depth = jnp.where(gid >= 0, dist * (-rays[:, 2]), 0.0)
            rgb = self._shade(d, origin, dirs, dist, gid, cam_fwd)
            hw = (cfg.height, cfg.width)
            out[name] = Image(
                rgb=rgb.reshape(*hw, 3),
                depth=depth.reshape(hw).astype(jnp.float32),
                geom_id=gid.reshape(hw).astype(jnp.int32),
            )
        return out


def save_png(path: str | pathlib.Path, rgb: np.ndarray | jax.Array) -> pathlib.Path:
    """Write one (H, W, 3) uint8 image as PNG (parent folders are created)."""
    path = pathlib.Path(path)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, rgb)
    return path


class StateRenderer:
    """Camera images of stored states (a dataset's `states`, a rollout's qpos trace).

    `env` is an `rgen_jax.sim.Env` with cameras. The states are rendered `chunk` at a time by one
    compiled `vmap` (the last chunk is padded), so sequences of any length share one program.
    """

    def __init__(self, env, chunk: int = 256):
        if env.renderer is None:
            raise ValueError("the environment has no cameras to render")
        self.cameras = env.renderer.cameras
        self.chunk = chunk
        self._nq = env.mj_model.nq
        self._render = jax.jit(jax.vmap(lambda q: env.renderer.render(env.posed(q))))

    def __call__(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """`states` (T, >= nq), qpos first -> {camera: (T, H, W, 3) uint8}."""
        qpos = np.asarray(states, np.float32)[:, : self._nq]
        n = len(qpos)
        parts = {c: [] for c in self.cameras}
        for i in range(0, n, self.chunk):
            q = qpos[i : i + self.chunk]
            pad = self.chunk - len(q)
            q = np.concatenate([q, np.repeat(q[-1:], pad, axis=0)]) if pad else q
            out = jax.device_get(self._render(q))
            for c in self.cameras:
                parts[c].append(np.asarray(out[c].rgb)[: self.chunk - pad])
        return {c: np.concatenate(p) if p else np.zeros((0,), np.uint8) for c, p in parts.items()}
