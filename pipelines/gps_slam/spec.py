"""The GPS/SLAM pipeline as ``scanloc run`` sees it (Berrabah et al. 2011): roles, options,
runner, writer: the GPS/INS/wheel-encoder integration filter EKF-I, and with a camera the visual
EKF-SLAM coupled with it. Light on purpose: the
heavy modules are named, and imported only when a run starts."""

from __future__ import annotations

from pipelines.registry import Needs, PipelineOption, PipelineSpec

SPEC = PipelineSpec(
    name="gps-slam",
    description="GPS/INS/wheel-encoder integration filter (EKF-I): an error-state INS in a local "
                "ENU frame, coupled with a visual EKF-SLAM (SIFT, local maps, loop closing) "
                "when the log has a camera; geo-referenced outputs, GPS outages",
    config="pipelines.gps_slam.runconfig:GpsSlamRunConfig",
    presets={"default": None, "paper": "paper"},
    # a run without GPS is possible, but only when asked for (gnss=none)
    requires=(Needs("gps", ("gps", "gnss_raw"),
                    "sensor_msgs/NavSatFix fixes or raw GNSS epochs (scanloc_msgs/GnssEpoch)",
                    waiver="gnss=none"),),
    accepts=("imu", "wheel_encoders", "odom", "ground_truth", "tf_static", "tf", "image",
             "image_info"),
    runner="pipelines.gps_slam.runner:make_runner",
    writer="pipelines.gps_slam.outputs:write_gps_slam_outputs",
    options=(
        PipelineOption("--gps-outage", "gps_outage", "Drop the fixes of a window START:DURATION "
                       "(s from the log start), repeatable; the dropped fixes are kept as "
                       "gps_dropped.tum for `scanloc eval`.", kind="multiple",
                       metavar="START:DURATION"),
        PipelineOption("--origin", "origin", "Origin of the local ENU frame (deg, deg, m above "
                       "the WGS-84 ellipsoid). Default: the first valid fix; without GPS "
                       "(--set gnss=none) required: the run starts there.",
                       metavar="LAT,LON,ALT"),
    ),
    topics_help="NavSatFix and/or raw GNSS epochs (scanloc_msgs/GnssEpoch: pseudo-ranges, "
                "fused tightly when present; a log without either needs --set gnss=none); Imu (strapdown at its rate; frame from TF), wheel "
                "encoders (JointState *left*/*right*) or nav_msgs/Odometry (body velocity), "
                "ground truth, /tf_static or /tf (IMU, antenna and camera poses); Image or "
                "CompressedImage with its CameraInfo (the visual SLAM, vslam.mode)",
)
