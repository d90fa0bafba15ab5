"""Properties of envs.render on a small tabletop MJCF built here (independent of envs/scene.py)."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import render as rd

R = 24  # pixels per side: enough to localise objects, cheap to compile and run on 2 cores

XML = """
<mujoco>
  <asset><material name="wood" rgba="0.6 0.45 0.3 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.3 0.3 0.3 1"/>
    <geom name="table" type="box" pos="0 0 0.2" size="0.4 0.4 0.02" material="wood" rgba="0 1 0 1"/>
    <geom name="hidden" type="box" pos="0 0 0.5" size="0.05 0.05 0.05" group="3" rgba="1 1 1 1"/>
    <camera name="third" pos="0 -0.9 0.6" xyaxes="1 0 0 0 0.5 0.866" fovy="45"/>
    <body name="red" pos="0 0 0.27">
      <joint name="slide_x" type="slide" axis="1 0 0"/>
      <joint name="slide_z" type="slide" axis="0 0 1"/>
      <geom name="red_box" type="box" size="0.05 0.05 0.05" rgba="1 0 0 1"/>
    </body>
    <geom name="sphere" type="sphere" pos="0.22 0.1 0.28" size="0.06" rgba="0 0.8 0 1"/>
    <geom name="capsule" type="capsule" pos="-0.22 0.1 0.28" size="0.03 0.05" rgba="0 0 1 1"/>
    <geom name="ellipsoid" type="ellipsoid" pos="0 0.25 0.28" size="0.08 0.04 0.06" rgba="1 1 0 1"
          contype="0" conaffinity="0"/>
    <body name="hand" pos="0 0 0.7">
      <geom type="sphere" size="0.01" rgba="0 0 0 0"/>
      <camera name="wrist" pos="0 0 0" xyaxes="1 0 0 0 1 0" fovy="60"/>
    </body>
  </worldbody>
</mujoco>
"""


def _forward(mx, qpos):
  return mjx.camlight(mx, mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=qpos)))


@pytest.fixture(scope="session")
def scene():
  m = mujoco.MjModel.from_xml_string(XML)
  mx = mjx.put_model(m)
  cams = rd.camera_ids(m, ("third", "wrist"))
  fwd = jax.jit(functools.partial(_forward, mx))
  draw = jax.jit(functools.partial(rd.render, mx, cameras=cams, image_size=R))
  draw_shadow = jax.jit(functools.partial(rd.render, mx, cameras=cams, image_size=R, shadows=True))
  params = rd.default_params(m, cams)
  data = fwd(jnp.zeros(m.nq))
  return dict(m=m, mx=mx, cams=cams, fwd=fwd, draw=draw, draw_shadow=draw_shadow, params=params,
              data=data, image=np.asarray(draw(data, params)))


def _project(m, point, cam="third", size=R):
  """Pinhole projection with native MuJoCo's camera pose: (row, col) as floats."""
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam)
  local = d.cam_xmat[cid].reshape(3, 3).T @ (np.asarray(point) - d.cam_xpos[cid])
  tan_half = np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
  u, v = local[0] / -local[2] / tan_half, local[1] / -local[2] / tan_half
  return (1 - v) / 2 * size - 0.5, (u + 1) / 2 * size - 0.5


def _red_mask(image):
  image = image.astype(int)
  return (image[..., 0] > 60) & (image[..., 1] < 20) & (image[..., 2] < 20)


def _centroid(mask):
  rows, cols = np.nonzero(mask)
  return rows.mean(), cols.mean()


def test_images_are_uint8_with_one_square_rgb_image_per_camera(scene):
  assert scene["image"].shape == (2, R, R, 3) and scene["image"].dtype == np.uint8


def test_red_box_projects_where_the_pinhole_model_says(scene):
  row, col = _project(scene["m"], (0, 0, 0.27))
  pixel = scene["image"][0, int(round(row)), int(round(col))]
  assert _red_mask(pixel[None])[0], pixel
  rows, cols = _centroid(_red_mask(scene["image"][0]))
  # The visible box (front and top faces) is centred near the projected centre.
  assert abs(cols - col) < 1.0 and abs(rows - row) < 2.0


def test_wrist_camera_looks_straight_down_at_the_box_top(scene):
  centre = scene["image"][1, R // 2 - 1 : R // 2 + 1, R // 2 - 1 : R // 2 + 1].reshape(-1, 3)
  assert _red_mask(centre).all()
  # The top face is flat, so Lambertian shading gives it one colour.
  assert len(np.unique(centre, axis=0)) == 1


def test_moving_the_body_moves_its_pixels_the_same_way(scene):
  rows0, cols0 = _centroid(_red_mask(scene["image"][0]))
  moved_x = np.asarray(scene["draw"](scene["fwd"](jnp.array([0.1, 0.0])), scene["params"]))
  moved_z = np.asarray(scene["draw"](scene["fwd"](jnp.array([0.0, 0.1])), scene["params"]))
  rows_x, cols_x = _centroid(_red_mask(moved_x[0]))
  rows_z, cols_z = _centroid(_red_mask(moved_z[0]))
  assert cols_x - cols0 > 1.5 and abs(rows_x - rows0) < 1.0  # +x world is image right
  assert rows0 - rows_z > 1.0 and abs(cols_z - cols0) < 0.5  # +z world is image up
  # The wrist camera (world-fixed here) sees +x as image right too.
  assert _centroid(_red_mask(moved_x[1]))[1] > _centroid(_red_mask(scene["image"][1]))[1] + 1.0


def test_ambient_only_light_gives_exactly_rgb_times_ambient(scene):
  params = scene["params"].replace(light_intensity=jnp.float32(0.0), ambient=jnp.float32(0.5))
  image = np.asarray(scene["draw"](scene["data"], params))
  sky = np.round(np.asarray(params.background) * 255).astype(np.uint8)
  red = np.array([128, 0, 0], np.uint8)  # round(255 * 0.5)
  hit_red = _red_mask(image[0])
  assert hit_red.any() and (image[0][hit_red] == red).all()
  assert not (image == sky).all(-1).all()


def test_light_direction_changes_pixels_and_shading_follows_the_normal(scene):
  image = scene["image"]
  flipped = np.asarray(scene["draw"](scene["data"], scene["params"].replace(
      light_dir=jnp.array([-0.3, -0.2, -1.0]))))
  assert (flipped != image).any()
  # Light from straight above: the box top (seen by the wrist camera) is at full brightness.
  p = scene["params"].replace(light_dir=jnp.array([0.0, 0.0, -1.0]), light_intensity=jnp.float32(0.5))
  top = np.asarray(scene["draw"](scene["data"], p))
  expected = np.round(255 * min(1.0, float(p.ambient + p.light_intensity)))
  assert top[1, R // 2, R // 2, 0] == expected


def test_zero_camera_offsets_reproduce_the_default_image_exactly(scene):
  perturbed = scene["params"].replace(cam_pos=scene["params"].cam_pos + 0.05,
                                      cam_rot=scene["params"].cam_rot + 0.05)
  back = perturbed.replace(cam_pos=jnp.zeros((2, 3)), cam_rot=jnp.zeros((2, 3)))
  assert (np.asarray(scene["draw"](scene["data"], perturbed)) != scene["image"]).any()
  np.testing.assert_array_equal(np.asarray(scene["draw"](scene["data"], back)), scene["image"])


def test_camera_offsets_act_in_the_camera_frame(scene):
  p = scene["params"]
  back = np.asarray(scene["draw"](scene["data"], p.replace(cam_pos=p.cam_pos.at[0, 2].set(0.4))))
  assert _red_mask(back[0]).sum() < _red_mask(scene["image"][0]).sum()  # stepping back: smaller
  # Rotating about the camera's +y (up) axis turns the view left, so the scene slides right.
  turned = np.asarray(scene["draw"](scene["data"], p.replace(cam_rot=p.cam_rot.at[0, 1].set(0.1))))
  shift = _centroid(_red_mask(turned[0]))[1] - _centroid(_red_mask(scene["image"][0]))[1]
  expected = np.tan(0.1) / np.tan(np.deg2rad(45) / 2) * R / 2
  assert abs(shift - expected) < 1.0


def test_rendering_is_deterministic_and_vmaps_over_states_and_params(scene):
  again = np.asarray(scene["draw"](scene["data"], scene["params"]))
  np.testing.assert_array_equal(again, scene["image"])
  batch_data = jax.tree.map(lambda x: jnp.stack([x, x]), scene["data"])
  dim = rd.recolour(scene["params"], 0, (0.0, 0.0, 0.0))
  batch_params = jax.tree.map(lambda a, b: jnp.stack([a, b]), scene["params"], dim)
  batch = np.asarray(jax.jit(jax.vmap(scene["draw"]))(batch_data, batch_params))
  np.testing.assert_array_equal(batch[0], scene["image"])
  np.testing.assert_array_equal(batch[1], np.asarray(scene["draw"](scene["data"], dim)))


def test_recolouring_a_geom_changes_only_its_own_pixels(scene):
  m = scene["m"]
  sphere = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "sphere")
  recoloured = np.asarray(scene["draw"](scene["data"], rd.recolour(scene["params"], sphere, (1, 0, 1))))
  changed = (recoloured != scene["image"]).any(-1)[0]
  row, col = _project(m, m.geom_pos[sphere])
  assert changed[int(round(row)), int(round(col))]
  rows, cols = np.nonzero(changed)
  # Every changed pixel lies within the sphere's projected disc (radius f * r / depth, plus a pixel).
  depth = np.linalg.norm(m.geom_pos[sphere] - np.array([0, -0.9, 0.6]))
  radius = 0.06 / depth / np.tan(np.deg2rad(45) / 2) * R / 2
  assert (np.hypot(rows - row, cols - col) <= radius * 1.2 + 1.0).all()
  assert (recoloured[0][changed][:, 1] == 0).all()  # magenta: no green left


def test_default_colours_use_the_material_and_skip_invisible_groups(scene):
  m, p = scene["m"], scene["params"]
  table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
  np.testing.assert_allclose(p.geom_rgba[table], m.mat_rgba[0])
  # The group-3 box sits in the wrist camera's view centre between camera and red box; it is skipped.
  assert _red_mask(scene["image"][1, R // 2, R // 2][None])[0]


def test_shadow_darkens_the_table_behind_the_box_to_ambient(scene):
  p = scene["params"].replace(light_dir=jnp.array([1.0, 0.0, -1.0]) / np.sqrt(2))
  lit = np.asarray(scene["draw"](scene["data"], p))
  shaded = np.asarray(scene["draw_shadow"](scene["data"], p))
  # The box (x in +-0.05, top at z 0.32) shades the table top (z 0.22) up to x = 0.15 under this
  # light; the wrist camera sees the table at x = 0.1 past the box's edge.
  row, col = _project(scene["m"], (0.1, 0.0, 0.22), cam="wrist")
  r, c = int(round(row)), int(round(col))
  wood = np.round(255 * np.asarray(p.geom_rgba[1, :3]) * float(p.ambient)).astype(np.uint8)
  np.testing.assert_array_equal(shaded[1, r, c], wood)
  assert (lit[1, r, c] > shaded[1, r, c]).all()
  # Pixels of the sphere's lit top cannot be in shadow: shadows only ever darken.
  assert (shaded.astype(int) <= lit.astype(int)).all()


def test_bad_pixel_chunk_is_rejected_naming_the_argument(scene):
  with pytest.raises(ValueError, match="pixel_chunk"):
    rd.render(scene["mx"], scene["data"], scene["params"], cameras=scene["cams"], image_size=R,
              pixel_chunk=0)


@pytest.mark.parametrize("size", [0, -3, 2.5, True])
def test_bad_image_size_is_rejected_naming_the_argument(scene, size):
  with pytest.raises(ValueError, match="image_size"):
    rd.render(scene["mx"], scene["data"], scene["params"], cameras=scene["cams"], image_size=size)


def test_unknown_camera_is_rejected_naming_the_argument(scene):
  with pytest.raises(ValueError, match="cameras: unknown camera 7"):
    rd.render(scene["mx"], scene["data"], scene["params"], cameras=(0, 7), image_size=R)
  with pytest.raises(ValueError, match="did you mean 'wrist'"):
    rd.camera_ids(scene["m"], ("wrsit",))


def test_params_for_another_camera_count_are_rejected(scene):
  with pytest.raises(AssertionError, match="cam_pos"):
    rd.render(scene["mx"], scene["data"], scene["params"], cameras=(0,), image_size=R)


def test_chunked_tracing_gives_the_same_image_as_tracing_all_pixels_at_once(scene):
  # 100 does not divide R * R = 576, so the remainder path is covered too.
  draw = jax.jit(functools.partial(rd.render, scene["mx"], cameras=scene["cams"], image_size=R,
                                   pixel_chunk=100))
  np.testing.assert_array_equal(np.asarray(draw(scene["data"], scene["params"])), scene["image"])


def test_warp_backend_without_warp_says_so(scene):
  pytest.importorskip("mujoco.mjx.warp")
  from mujoco.mjx import warp as mjx_warp
  if mjx_warp.WARP_INSTALLED:
    pytest.skip("warp-lang is installed here")
  with pytest.raises(RuntimeError, match="warp-lang is not importable"):
    rd.warp_context(scene["m"], ("third",), image_size=R, batch=1)


def test_a_camera_offset_renders_as_the_camera_moved_by_it_in_its_own_frame(scene):
  # the third camera is tilted, so an offset along its own axes differs from one along the world's
  cam, off = scene["cams"][0], jnp.array([0.05, -0.03, 0.2])
  p = scene["params"]
  shifted = np.asarray(scene["draw"](scene["data"], p.replace(cam_pos=p.cam_pos.at[0].set(off))))
  moved = scene["data"].replace(cam_xpos=scene["data"].cam_xpos.at[cam].add(scene["data"].cam_xmat[cam] @ off))
  want = np.asarray(scene["draw"](moved, p))
  assert (shifted[0] != scene["image"][0]).any()
  assert np.abs(shifted.astype(int) - want.astype(int)).max() <= 1


def test_only_the_light_direction_matters_not_its_length(scene):
  p = scene["params"]
  np.testing.assert_array_equal(np.asarray(scene["draw"](scene["data"], p.replace(light_dir=2 * p.light_dir))),
                                scene["image"])


def test_a_lit_surface_with_nothing_above_it_keeps_its_light_with_shadows_on(scene):
  # a shadow ray starts off its own surface (toward the light), so it never shades the surface itself
  p = scene["params"].replace(light_dir=jnp.array([0.0, 0.0, -1.0]))
  lit = np.asarray(scene["draw"](scene["data"], p))
  shaded = np.asarray(scene["draw_shadow"](scene["data"], p))
  top = (slice(R // 2 - 1, R // 2 + 1),) * 2  # the red box's top in the wrist view
  np.testing.assert_array_equal(shaded[1][top], lit[1][top])
