"""Ray-cast cameras against C `mujoco.mj_ray`, on every primitive type and on the Panda scene."""

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from rgen_jax.sim import render

_PRIMITIVES = """
<mujoco>
  <compiler angle="radian"/>
  <asset><material name="m" rgba="0.5 0.5 0.5 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.3 0.3 0.3 1"/>
    <geom name="ghost" type="sphere" size="0.3" pos="0 0 0.5" rgba="1 1 1 0"/>
    <body pos="0.3 0.2 0.3" euler="0.3 0.5 0.1"><geom type="box" size="0.1 0.05 0.08"/></body>
    <body pos="-0.3 0.25 0.3" euler="1.0 0.2 0.4"><geom type="capsule" size="0.05 0.12"/></body>
    <body pos="0.3 -0.3 0.25" euler="0.4 1.1 0.2"><geom type="cylinder" size="0.07 0.1"/></body>
    <body pos="-0.25 -0.3 0.3" euler="0.2 0.3 0.9">
      <geom type="ellipsoid" size="0.12 0.06 0.09"/>
    </body>
    <body pos="0.0 0.0 0.2"><geom type="sphere" size="0.08" material="m"/></body>
    <body pos="0.0 0.4 0.5"><geom type="box" size="0.05 0.05 0.05" group="4"/></body>
    <camera name="top" pos="0 -1.2 1.4" xyaxes="1 0 0 0 0.76 0.65" fovy="60"/>
  </worldbody>
</mujoco>
"""


def _c_rays(model, data, cam_id, rays_cam, geomgroup):
    rot = data.cam_xmat[cam_id].reshape(3, 3)
    origin = data.cam_xpos[cam_id]
    group = np.zeros(6, np.uint8)
    group[list(geomgroup)] = 1
    dists, ids = [], []
    gid = np.zeros(1, np.int32)
    for r in rays_cam:
        vec = rot @ r
        dists.append(mujoco.mj_ray(model, data, origin, vec, group, 1, -1, gid))
        ids.append(int(gid[0]))
    return np.array(dists), np.array(ids)


def _check_parity(model, cam, geomgroup, qpos=None, n_pixels=None, seed=0):
    data = mujoco.MjData(model)
    if qpos is not None:
        data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    cfg = render.RenderConfig(height=32, width=40, geomgroup=geomgroup)
    renderer = render.Renderer(model, (cam,), cfg)
    mx = mjx.put_model(model, impl="jax")
    dx = mjx.put_data(model, data, impl="jax")
    image = jax.jit(renderer.render)(dx)[cam]
    cam_id = model.camera(cam).id
    rays = render.camera_rays(float(model.cam_fovy[cam_id]), cfg.height, cfg.width)
    pix = np.arange(len(rays))
    if n_pixels is not None:
        pix = np.random.default_rng(seed).choice(len(rays), n_pixels, replace=False)
    dist, gid = _c_rays(model, data, cam_id, rays[pix], geomgroup)
    ours_id = np.asarray(image.geom_id).reshape(-1)[pix]
    ours_depth = np.asarray(image.depth).reshape(-1)[pix]
    # Pixels that graze a silhouette can differ in float32; allow at most 1% of them.
    same = ours_id == gid
    assert same.mean() >= 0.99, f"{(~same).sum()} of {len(pix)} pixels hit another geom"
    hit = same & (gid >= 0)
    np.testing.assert_allclose(
        ours_depth[hit], dist[hit] * -rays[pix][hit, 2], atol=2e-4, rtol=1e-4
    )
    assert np.all(ours_depth[gid < 0] == 0)
    del mx
    return image, gid


def test_every_primitive_type_matches_mj_ray():
    model = mujoco.MjModel.from_xml_string(_PRIMITIVES)
    image, gid = _check_parity(model, "top", (0, 1, 2))
    seen = set(np.unique(gid)) - {-1}
    types = {int(model.geom_type[g]) for g in seen}
    assert types == {
        int(t)
        for t in (
            mujoco.mjtGeom.mjGEOM_PLANE,
            mujoco.mjtGeom.mjGEOM_BOX,
            mujoco.mjtGeom.mjGEOM_CAPSULE,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            mujoco.mjtGeom.mjGEOM_ELLIPSOID,
            mujoco.mjtGeom.mjGEOM_SPHERE,
        )
    }
    # The transparent sphere and the group-4 box are never drawn.
    assert model.geom("ghost").id not in seen
    assert image.rgb.dtype == jnp.uint8 and image.rgb.shape == (32, 40, 3)


@pytest.mark.parametrize("cam", ["agentview", "robot0_eye_in_hand", "sideview"])
def test_panda_scene_pixels_match_mj_ray(box_model, cam):
    rng = np.random.default_rng(4)
    qpos = box_model.qpos0.copy()
    qpos[:7] = [0.2, 0.5, -0.1, -2.0, 0.1, 2.6, 0.5] + rng.normal(0, 0.05, 7)
    _check_parity(box_model, cam, (0, 1, 2), qpos=qpos, n_pixels=300)


@pytest.mark.fast_compile
def test_cached_static_hits_equal_full_cast(box_model):
    """A world-fixed camera casts only the moving geoms per render; the images stay the same."""
    cams = ("agentview", "robot0_eye_in_hand")
    cached = render.Renderer(box_model, cams)
    full = render.Renderer(box_model, cams, render.RenderConfig(cache_static=False))
    assert set(cached._static_hits) == {box_model.camera("agentview").id}
    moving = sum(len(sel) for _, sel, _ in cached._moving_groups)
    assert moving < len(cached.geom_ids)  # floor, table, mount and robot base are cached
    rng = np.random.default_rng(7)
    qpos = np.tile(box_model.qpos0, (3, 1))
    qpos[:, :7] = [0.2, 0.5, -0.1, -2.0, 0.1, 2.6, 0.5] + rng.normal(0, 0.3, (3, 7))
    mx = mjx.put_model(box_model, impl="jax")

    def posed(q):
        d = mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=q))
        return mjx.camlight(mx, mjx.com_pos(mx, d))

    d = jax.vmap(posed)(qpos)
    a = jax.jit(jax.vmap(cached.render))(d)
    b = jax.jit(jax.vmap(full.render))(d)
    for cam in cams:
        assert (np.asarray(a[cam].geom_id) == np.asarray(b[cam].geom_id)).mean() > 0.999
        np.testing.assert_allclose(a[cam].depth, b[cam].depth, atol=1e-5)
        assert np.abs(np.asarray(a[cam].rgb, int) - np.asarray(b[cam].rgb, int)).max() <= 1


def test_renderer_rejects_bad_input(box_model):
    with pytest.raises(ValueError, match="no camera 'nope'"):
        render.Renderer(box_model, ("nope",))
    spec = mujoco.MjSpec.from_string(
        '<mujoco><asset><mesh name="t" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>'
        '<worldbody><geom type="mesh" mesh="t"/><camera name="c"/></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="only primitive geoms"):
        render.Renderer(spec.compile(), ("c",))


def test_save_png_round_trip(tmp_path):
    rgb = (np.arange(84 * 84 * 3) % 256).astype(np.uint8).reshape(84, 84, 3)
    path = render.save_png(tmp_path / "sub" / "x.png", rgb)
    np.testing.assert_array_equal(iio.imread(path), rgb)
    with pytest.raises(ValueError, match="uint8"):
        render.save_png(tmp_path / "y.png", rgb.astype(np.float32))
