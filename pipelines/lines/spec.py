"""The line tracker as ``scanloc run`` sees it (Pears 2000): roles, options, runner, writer.
Light on purpose: the heavy modules are named, and imported only when a run starts."""

from __future__ import annotations

from pipelines.registry import Needs, PipelineOption, PipelineSpec

SPEC = PipelineSpec(
    name="lines",
    description="EKF extraction and tracking of line segments, one cycle per range sample, on a "
                "rotating-head triangulation laser or a fixed 2-D scanner (Pears 2000)",
    config="pipelines.lines.runconfig:LinesRunConfig",
    presets={"default": None, "paper": "paper", "planar": "planar"},
    requires=(Needs("scan", ("scan",), "sensor_msgs/LaserScan"),
              Needs("odometry", ("odom", "wheel_encoders"),
                    "nav_msgs/Odometry or wheel encoders (JointState *left*/*right*)",
                    waiver="odometry=none")),
    accepts=("head_joints", "ground_truth", "tf_static", "tf"),
    runner="pipelines.lines.runner:make_runner",
    writer="pipelines.lines.outputs:write_lines_outputs",
    options=(
        PipelineOption("--export-mcap", "export_mcap", "Also put into result.mcap the scans, TF "
                       "and the tracked segments as visualization_msgs/MarkerArray line strips "
                       "(Foxglove 3-D panel).", kind="flag", default=False),
        PipelineOption("--csv", "csv", "Also write tracks.csv (the rows of tracks.parquet).",
                       kind="flag", default=False),
    ),
    topics_help="LaserScan (ranges, intensities, time_increment); vehicle motion from "
                "nav_msgs/Odometry or wheel encoders (JointState *left*/*right*); the head angle "
                "from a JointState (role head_joints) or /tf; /tf_static (sensor offsets); "
                "ground truth (scoring against <log>.segments.json)",
)
