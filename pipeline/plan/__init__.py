"""The plan stage: LoCoMo parallel-jaw grasps on the source mesh's chosen region.

Adjigble et al., "Model-free and learning-free grasping by Local Contact Moment
matching" (IROS 2018), as de Farias et al. (ICRA 2022) use it: only grasps with both
fingers in the user's region are kept, ranked by the product of the two contacts'
LoCoMo metrics against the pads, times how square the pads meet the surface, where on
the region the grasp sits and how upright its approach is. The tcp frame:
docs/architecture.md, "Frames".

    plan_grasps(vertices, faces, region, table_z=0.0) -> GraspSet, best first
    approach_poses(grasps) -> {"pregrasp", "grasp", "postgrasp"}

Modules: `cloud` (voxel cloud with normals), `locomo` (zero-moment shift, metric,
antipodal pairs), `poses` (gripper poses from contacts), `collision` (gripper boxes
against the cloud and the table), `planner` (the stage), `params`. Its benchmark is
`pipeline.bench.plan` (`python -m pipeline.bench.plan`: time and grasps on the dataset's
regions).

Pure numpy/scipy; deterministic; independent of the mesh's vertex and face order.
"""

from __future__ import annotations

#: Bump when the planner's results change for the same inputs; it enters cache keys.
VERSION = 1

from pipeline.plan.cloud import Cloud, sample_cloud  # noqa: E402
from pipeline.plan.collision import closing_blocked, gripper_collides  # noqa: E402
from pipeline.plan.locomo import antipodal_pairs, locomo_metric, zero_moment_shift  # noqa: E402
from pipeline.plan.params import PlanParams  # noqa: E402
from pipeline.plan.planner import approach_poses, plan_grasps  # noqa: E402

__all__ = [
    "VERSION",
    "Cloud",
    "PlanParams",
    "antipodal_pairs",
    "approach_poses",
    "closing_blocked",
    "gripper_collides",
    "locomo_metric",
    "plan_grasps",
    "sample_cloud",
    "zero_moment_shift",
]
