"""What the cameras see: RGB, depth, segmentation, point clouds, the observation dict, and the camera geometry that
projects world points into a frame.

A part of TabletopEnv (env.py), which composes it with the others: its methods read the env's MuJoCo model and
data and the ids TabletopEnv caches at construction (`_body`, `_cam`, ...).
"""
import mujoco
import numpy as np

from . import pointcloud

CAMERAS = ("agentview", "eye_in_hand")
# Segmentation's object types as plain ints: compared with MuJoCo's enum objects, a numpy array is compared
# element by element in Python (about 9 ms a 64 px frame, most of a point cloud's cost).
SEG_GEOM, SEG_FLEX, SEG_SKIN = (int(t) for t in (mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_FLEX,
                                                 mujoco.mjtObj.mjOBJ_SKIN))
FLEX_DRAWN_AS = (SEG_FLEX, SEG_SKIN)   # a cloth's pixels, a rope's


class Views:
    def _renderer_for_size(self) -> mujoco.Renderer:
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = mujoco.Renderer(self.model, s, s)
        return self._renderer

    def render(self, camera: str = "agentview") -> np.ndarray:
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")
        r = self._renderer_for_size()
        r.update_scene(self.data, camera=self._cam[camera])
        return r.render()

    def depth(self, camera: str = "agentview") -> np.ndarray:
        r = self._renderer_for_size()
        r.enable_depth_rendering()
        try:
            r.update_scene(self.data, camera=self._cam[camera])
            return r.render().astype(np.float32)
        finally:
            r.disable_depth_rendering()

    def _segment(self, camera: str) -> np.ndarray:
        """[H, W, 2] MuJoCo's segmentation render: (object id, object type) per pixel."""
        r = self._renderer_for_size()
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=self._cam[camera])
            return r.render()
        finally:
            r.disable_segmentation_rendering()

    def geom_ids(self, camera: str = "agentview", seg=None) -> np.ndarray:
        """[H, W] int: the MuJoCo geom each pixel shows, -1 for the background (and for a flex, drawn by itself
        or by a skin)."""
        seg = self._segment(camera) if seg is None else seg
        return np.where(seg[..., 1] == SEG_GEOM, seg[..., 0], -1)

    def segmentation(self, camera: str = "agentview", seg=None) -> np.ndarray:
        """[H, W] int: the prop each pixel shows (its index in object_names), -1 for anything else."""
        seg = self._segment(camera) if seg is None else seg
        props = self._geom_to_prop[self.geom_ids(camera, seg)]     # -1 indexes the "no prop" slot
        flex = seg[..., 1] == SEG_FLEX     # a cloth is drawn by its flex, not by geoms
        props[flex] = self._flex_to_prop[seg[..., 0][flex]]
        skin = seg[..., 1] == SEG_SKIN     # a rope by its skin
        props[skin] = self._skin_to_prop[seg[..., 0][skin]]
        return props

    def surface_points(self, cameras=CAMERAS) -> dict:
        """Every pixel of `cameras` that shows a prop or the gripper inside the workspace, back-projected into
        the world: {"xyz" [M, 3] metres, "rgb" [M, 3] in [0, 1], "geom" [M] geom ids, -1 on a rope or a cloth}.
        The table, the floor and the background are dropped by segmentation (pointcloud.py)."""
        parts = []
        for camera in cameras:
            cid = self._cam[camera]
            xyz = pointcloud.backproject(self.depth(camera), self.model.cam_fovy[cid], self.data.cam_xpos[cid],
                                         self.data.cam_xmat[cid])
            seg = self._segment(camera)
            geoms, rgb = self.geom_ids(camera, seg), self.render(camera)
            shown = (geoms >= 0) & ~np.isin(geoms, self._scenery) | np.isin(seg[..., 1], FLEX_DRAWN_AS)
            keep = shown & pointcloud.in_workspace(xyz)
            parts.append((xyz[keep], rgb[keep] / 255.0, geoms[keep]))
        return {key: np.concatenate([part[k] for part in parts]) for k, key in enumerate(("xyz", "rgb", "geom"))}

    def point_cloud(self, n_points: int, seed: int = 0) -> np.ndarray:
        """[n_points, 6] float32, xyz (world, m) + rgb: both cameras' surface points, farthest-point sampled
        (the first point drawn by `seed`). More points than the cameras see is a PointCloudError."""
        points = self.surface_points()
        keep = pointcloud.farthest_point_sample(points["xyz"], n_points, seed)
        return np.concatenate([points["xyz"][keep], points["rgb"][keep]], axis=1).astype(np.float32)

    def _observation(self) -> dict:
        d = self.data
        ee_pos = d.qpos[self._arm_ee_qpos[:, :3]].astype(np.float32)    # [arms, 3]
        ee_yaw = d.qpos[self._arm_ee_qpos[:, 3:]].astype(np.float32)
        obs = {"ee_pos": ee_pos.ravel(), "ee_yaw": ee_yaw.ravel(),
               "gripper_states": d.qpos[self._arm_finger_qpos].astype(np.float32).ravel(),
               "ee_states": np.concatenate([ee_pos, ee_yaw], axis=1).ravel()}
        if self.render_observations:
            obs.update(self._images())
        return obs

    def _images(self) -> dict:
        images = {f"{cam}_rgb": self.render(cam) for cam in self.config.cameras}
        if self.config.depth:
            images["agentview_depth"] = self.depth("agentview")
        if self.config.segmentation:
            images["agentview_seg"] = self.segmentation("agentview")
        if self.config.point_cloud:
            images["point_cloud"] = self.point_cloud(self.config.point_cloud)
        return images

    def observe(self) -> dict:
        obs = self._observation()
        if not self.render_observations:
            obs.update(self._images())
        return obs

    # ------------------------------------------------------------------ camera geometry
    def camera_matrix(self, camera: str = "agentview") -> np.ndarray:
        """[3, 4] world (homogeneous) -> pixel (homogeneous), u = column, v = row, origin top-left,
        pixel (i, j) covering [j, j+1) x [i, i+1)."""
        cid = self._cam[camera]
        size = self.config.image_size
        focal = 0.5 * size / np.tan(np.deg2rad(self.model.cam_fovy[cid]) / 2)
        intrinsics = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
        rotation = self.data.cam_xmat[cid].reshape(3, 3)       # columns: camera x, y, z in world
        world_to_cam = np.hstack([rotation.T, -rotation.T @ self.data.cam_xpos[cid][:, None]])
        flip = np.diag([1.0, -1.0, -1.0])                      # camera looks along -z, image rows go down
        return intrinsics @ flip @ world_to_cam

    def project(self, points_world, camera: str = "agentview") -> np.ndarray:
        points = np.atleast_2d(np.asarray(points_world, np.float64))
        homogeneous = np.hstack([points, np.ones((len(points), 1))]) @ self.camera_matrix(camera).T
        return homogeneous[:, :2] / homogeneous[:, 2:3]
