"""Point clouds: back-projection inverts the camera's projection, a cube's points lie on its faces, the
table and floor are dropped, farthest-point sampling is seeded and spread, too many points is a named error."""
import numpy as np
import pytest

from vlaos_core.sim import EnvConfig, make_env
from vlaos_core.sim.pointcloud import PointCloudError, backproject, farthest_point_sample

TASK = "goal/put_red_cube_in_bowl"


@pytest.fixture(scope="module")
def env():
    env = make_env(TASK, EnvConfig(image_size=96))
    env.reset(seed=3)
    yield env
    env.close()


def test_backprojected_pixel_centres_project_back_onto_themselves(env):
    for camera in ("agentview", "eye_in_hand"):
        cid = env._cam[camera]
        xyz = backproject(env.depth(camera), env.model.cam_fovy[cid], env.data.cam_xpos[cid], env.data.cam_xmat[cid])
        rows, cols = np.mgrid[0:96:7, 0:96:7]
        pixels = env.project(xyz[rows, cols].reshape(-1, 3), camera)
        np.testing.assert_allclose(pixels, np.stack([cols.ravel() + 0.5, rows.ravel() + 0.5], 1), atol=1e-6)


def test_a_cubes_points_lie_on_its_faces_within_2_mm_and_the_table_is_dropped(env):
    points = env.surface_points()
    (cube,) = env._prop_geoms["red cube"]
    on_cube = points["geom"] == cube
    assert on_cube.sum() > 50   # both cameras see it
    local = (points["xyz"][on_cube] - env.data.geom_xpos[cube]) @ env.data.geom_xmat[cube].reshape(3, 3)
    distance_to_surface = np.max(np.abs(local) - env.model.geom_size[cube], axis=1)   # 0 on a face of the box
    assert np.abs(distance_to_surface).max() < 0.002
    assert not np.isin(points["geom"], env._scenery).any() and (points["geom"] >= 0).all()
    assert (points["xyz"][:, 2] > -0.005).all()   # nothing below the table top survives
    assert (0 <= points["rgb"]).all() and (points["rgb"] <= 1).all()


def test_point_clouds_are_seeded_xyz_rgb_and_refuse_more_points_than_are_visible(env):
    cloud = env.point_cloud(256, seed=0)
    assert cloud.shape == (256, 6) and cloud.dtype == np.float32
    np.testing.assert_array_equal(cloud, env.point_cloud(256, seed=0))
    visible = len(env.surface_points()["xyz"])
    with pytest.raises(PointCloudError,
                       match=rf"asked for {visible + 1} points of a cloud of {visible} visible points"):
        env.point_cloud(visible + 1)


def test_farthest_point_sampling_covers_the_cloud_before_repeating_a_region():
    rng = np.random.default_rng(0)
    clusters = np.concatenate([rng.normal(c, 0.01, (100, 3)) for c in ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1))])
    chosen = farthest_point_sample(clusters, 4, seed=1)
    assert sorted(chosen // 100) == [0, 1, 2, 3]   # one point in each cluster
    assert sorted(farthest_point_sample(clusters, 400)) == list(range(400))
    with pytest.raises(PointCloudError, match="expected 1 <= n <= 400"):
        farthest_point_sample(clusters, 0)


def test_the_point_cloud_observation_follows_its_spec_and_the_config_checks_its_count():
    env = make_env(TASK, EnvConfig(image_size=32, cameras=("agentview",), point_cloud=32))
    cloud = env.reset(seed=0).observation["point_cloud"]
    spec = env.observation_spec()["point_cloud"]
    assert cloud.shape == spec.shape == (32, 6) and cloud.dtype == spec.dtype
    assert EnvConfig.from_dict(EnvConfig(point_cloud=8).to_dict()) == EnvConfig(point_cloud=8)
    assert "point_cloud" not in EnvConfig().to_dict()   # absent means 0: older files' settings still match
    with pytest.raises(ValueError, match=r"point_cloud=-1: expected a number of points >= 0"):
        EnvConfig(point_cloud=-1)
