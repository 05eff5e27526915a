"""Point clouds from the cameras' depth: back-projection into the world frame and farthest-point sampling.

    xyz = backproject(depth, fovy_deg, cam_pos, cam_mat)      # [H, W, 3] world coordinates of every pixel
    keep = farthest_point_sample(points, n, seed)             # indices of n points spread over the cloud

MuJoCo's renderer gives metric depth along the optical axis; a camera looks along its -Z axis with +Y up and
+X to the right, and its vertical field of view fixes the focal length, f = (H / 2) / tan(fovy / 2) pixels.
TabletopEnv.point_cloud fuses both cameras, drops the table, floor and background by segmentation, crops to
the workspace and samples a fixed number of points (each xyz + rgb), as the paper's 3D model does.
"""
import numpy as np

WORKSPACE = (np.array([-0.5, -0.4, -0.01]), np.array([0.5, 0.5, 0.6]))   # world-frame box kept (m)


class PointCloudError(ValueError):
    """A point cloud that cannot be made as asked (e.g. more points than the cameras see)."""


def focal_length(fovy_deg: float, height: int) -> float:
    return (height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)


def backproject(depth: np.ndarray, fovy_deg: float, cam_pos: np.ndarray, cam_mat: np.ndarray) -> np.ndarray:
    """World coordinates [H, W, 3] of each pixel's surface point, from metric depth [H, W] and the camera's
    world position [3] and rotation [3, 3] (columns: the camera's x, y, z axes, as MuJoCo's cam_xmat)."""
    h, w = depth.shape
    f = focal_length(fovy_deg, h)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)   # pixel centres; row 0 is the image top
    camera = np.stack([(u - w / 2) * depth / f, -(v - h / 2) * depth / f, -depth], axis=-1)
    return camera @ np.asarray(cam_mat).reshape(3, 3).T + np.asarray(cam_pos)


def farthest_point_sample(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Indices of `n` of `points` [M, 3], each the farthest from those chosen before (the first drawn by
    `seed`): an even cover of the cloud, so thin parts (a gripper finger, a handle) keep their points."""
    m = len(points)
    if not 1 <= n <= m:
        raise PointCloudError(f"asked for {n} points of a cloud of {m} visible points; expected 1 <= n <= {m} "
                              "(lower the point count or raise the image size)")
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = np.random.default_rng(seed).integers(m)
    # One contiguous array per axis, updated in place: a sum over the short axis of [M, 3] and its temporaries
    # cost several times more, for the same squared distances (the same points are chosen).
    x, y, z = (np.ascontiguousarray(points[:, k]) for k in range(3))
    distance, squared, term = np.full(m, np.inf), np.empty_like(x), np.empty_like(x)
    for i in range(1, n):
        c = chosen[i - 1]
        np.subtract(x, x[c], out=squared)
        squared *= squared
        for axis in (y, z):
            np.subtract(axis, axis[c], out=term)
            term *= term
            squared += term
        np.minimum(distance, squared, out=distance)
        chosen[i] = int(np.argmax(distance))
    return chosen


def in_workspace(xyz: np.ndarray) -> np.ndarray:
    low, high = WORKSPACE
    return np.all((xyz >= low) & (xyz <= high), axis=-1)
