"""The 3D input: a point cloud [B, N, 6] (xyz in the world frame, metres; rgb in [0, 1]) -> [B, G, dim] tokens
that the action head (or H's low-level encoder) attends to beside the VLM's keys and values.

One level of PointNet++ set abstraction, small enough to read at once (DP3's encoder is a per-point MLP and one
max-pool; this keeps G local tokens instead of one, so the head can attend to where things are):
  - centres: the first G points. The env's clouds are farthest-point ordered (sim/pointcloud.py), so the first
    G already spread over the scene;
  - each point joins its nearest centre (a centre is its own nearest, so no group is empty);
  - a shared MLP embeds (xyz - centre, rgb) per point, and a max over each group makes the group's feature;
  - the token is that feature plus an embedding of the centre's position, layer-normalised.
"""
import torch
import torch.nn as nn

POINT_TOKENS = 16      # G: tokens per cloud
POSITION_SCALE = 10.0  # metres -> decimetres, so the MLPs see inputs of order 1 (the workspace is +-0.3 m)


class PointEncoder(nn.Module):
    def __init__(self, dim: int, tokens: int = POINT_TOKENS, hidden: int = 64):
        super().__init__()
        self.tokens = tokens
        self.point_mlp = nn.Sequential(nn.Linear(6, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.centre_mlp = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 6 or points.shape[1] < self.tokens:
            raise ValueError(f"PointEncoder: points have shape {tuple(points.shape)}; expected [B, N, 6] "
                             f"(xyz + rgb) with N >= {self.tokens} points")
        xyz, rgb = points[..., :3] * POSITION_SCALE, points[..., 3:]
        centres, nearest = group_points(xyz, self.tokens)                         # [B, G, 3], [B, N]
        own_centre = centres.gather(1, nearest[..., None].expand(-1, -1, 3))
        features = self.point_mlp(torch.cat([xyz - own_centre, rgb], dim=-1))   # [B, N, dim]
        index = nearest[..., None].expand(-1, -1, features.shape[-1])
        pooled = features.new_zeros(features.shape[0], self.tokens, features.shape[-1])
        pooled = pooled.scatter_reduce(1, index, features, reduce="amax", include_self=False)
        return self.norm(pooled + self.centre_mlp(centres))


def group_points(xyz: torch.Tensor, tokens: int = POINT_TOKENS) -> tuple[torch.Tensor, torch.Tensor]:
    """xyz [B, N, 3] in farthest-point order -> (centres [B, G, 3]: the first G points, nearest [B, N]: the
    group of each point)."""
    centres = xyz[:, :tokens]
    return centres, torch.cdist(xyz, centres).argmin(-1)


def newest_cloud(batch: dict, n_points: int) -> torch.Tensor:
    """The batch's point cloud of the newest frame, [B, N, 6], checked against the model's point count."""
    if "points" not in batch:
        raise ValueError(f"a model with point_cloud={n_points} got a batch without 'points' (keys {sorted(batch)}); "
                         "expected demos collected with --point-cloud N read with DatasetConfig.point_cloud=True, "
                         "or closed-loop observations with EnvConfig.point_cloud=N")
    points = batch["points"]
    if points.dim() != 4 or points.shape[2:] != (n_points, 6):
        raise ValueError(f"the batch's points have shape {tuple(points.shape)}; expected [B, n_hist, {n_points}, 6] "
                         f"(the model was built for point_cloud={n_points})")
    return points[:, -1]
