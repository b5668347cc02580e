"""The ICP pipeline as ``scanloc run`` sees it (Barczyk et al. 2015): roles, options, runner,
writer. Light on purpose: the heavy modules are named, and imported only when a run starts."""

from __future__ import annotations

from pipelines.registry import Needs, PipelineOption, PipelineSpec

SPEC = PipelineSpec(
    name="icp",
    description="point-to-plane ICP against a 3-D map fused with odometry in an Invariant EKF "
                "and a Multiplicative EKF",
    config="pipelines.icp.localizer:IcpRunConfig",
    presets={"default": None, "paper": "paper"},
    requires=(Needs("depth", ("depth_points", "depth_image"),
                    "an organized PointCloud2 or a 16UC1/32FC1 Image (+ CameraInfo)"),),
    accepts=("camera_info", "wheel_encoders", "odom", "imu", "ground_truth", "tf_static", "tf"),
    runner="pipelines.icp.runner:make_runner",
    writer="pipelines.icp.outputs:write_icp_outputs",
    options=(
        PipelineOption("--filter", "filter_name", "Which filter(s) to run side by side on the "
                       "same ICP output.", kind="choice", choices=("iekf", "mekf", "both"),
                       default="both"),
        PipelineOption("--map", "map_path", "Prior map (PLY or PCD, world frame). Default: "
                       "LOG-STEM.map.ply beside the log.", kind="path", metavar="MAP"),
        PipelineOption("--map-from-first-scan", "map_from_first_scan", "Build the map from the "
                       "first scan at the initial pose (then aggregate).", kind="flag",
                       default=False),
    ),
    topics_help="depth: an organized PointCloud2, or a 16UC1/32FC1 Image with its CameraInfo; "
                "odometry: wheel encoders (JointState *left*/*right*) or nav_msgs/Odometry; "
                "optional: Imu (gyro), ground truth (initial pose, written beside the result), "
                "/tf_static or /tf (the body -> depth camera extrinsic)",
)
