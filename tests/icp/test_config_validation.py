"""Every field of ``IcpConfig`` / ``IcpRunConfig`` is validated where it enters (``__post_init__``):
a bad value is a one-line ``ConfigError`` naming its dotted key, never a value that travels on
into NumPy or the scan worker; the boundary values are accepted."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from formats.config_io import Overrides, build_config
from formats.errors import ConfigError
from pipelines.icp.config import IcpConfig
from pipelines.icp.localizer import IcpRunConfig

NAN, INF = float("nan"), float("inf")

# (dotted key, bad value, fragment of the message); the message must also start with the key.
BAD: list[tuple[str, Any, str]] = [
    ("icp.n_pairs", 0, "must be >= 1"),
    ("icp.n_buckets", 0, "must be >= 1"),
    ("icp.n_buckets", 3001, "must be <= icp.n_pairs (3000)"),
    ("icp.sampling", "random", "expected 'normal_space' or 'uniform'"),
    ("icp.candidate_factor", 0, "must be >= 1"),
    ("icp.edge_jump_rel", -0.01, "must be >= 0"),
    ("icp.edge_jump_rel", NAN, "must be finite"),
    ("icp.edge_jump_abs_m", -0.02, "must be >= 0"),
    ("icp.edge_radius_px", -3, "must be in [0, 100]"),
    ("icp.edge_radius_px", 10**20, "must be in [0, 100]"),
    ("icp.normal_radius_px", 0, "must be in [1, 100]"),
    ("icp.normal_radius_px", 100_000, "must be in [1, 100]"),  # was a 1.2 TiB allocation
    ("icp.normal_min_points", 2, "must be >= 3"),
    ("icp.normal_min_points", 40402, "must be <= 40401"),  # the widest window (radius None)
    ("icp.min_range_m", -0.1, "must be >= 0"),
    ("icp.min_range_m", 5.0, "icp.max_range_m: must be > icp.min_range_m (5)"),
    ("icp.max_range_m", 0.3, "must be > icp.min_range_m (0.3)"),
    ("icp.max_range_m", INF, "must be finite"),
    ("icp.reject_distance_m", 0.0, "must be > 0"),
    ("icp.reject_normal_angle_deg", -45.0, "must be in (0, 90]"),
    ("icp.reject_normal_angle_deg", 91.0, "must be in (0, 90]"),
    ("icp.max_iterations", 0, "must be >= 1"),
    ("icp.stop_rotation_rad", -1e-6, "must be > 0 or none"),
    ("icp.stop_rotation_rad", NAN, "must be finite"),
    ("icp.stop_translation_m", 0.0, "must be > 0 or none"),
    ("icp.min_pairs", 0, "must be >= 1"),
    ("icp.min_pairs", 3001, "must be <= icp.n_pairs (3000)"),
    ("icp.kdtree_workers", 0, "must be -1 or in [1, 1024]"),
    ("icp.kdtree_workers", -2, "must be -1 or in [1, 1024]"),
    ("icp.kdtree_workers", 2**63, "must be -1 or in [1, 1024]"),  # scipy: OverflowError
    ("icp.covariance_method", "eq15", "expected 'eq14', 'hessian' or 'sensor'"),
    ("icp.delta_m", 0.0, "must be > 0"),
    ("icp.delta_m", -INF, "must be finite"),
    ("icp.sigma_m", -0.01, "must be > 0"),
    ("icp.depth_noise_per_m", 0.0, "must be > 0"),
    ("icp.map_error_m", -1e-3, "must be >= 0"),
    ("icp.degeneracy_rel_eig", -1e-4, "must be in [0, 1)"),
    ("icp.degeneracy_rel_eig", 1.0, "must be in [0, 1)"),
    ("icp.weak_rel_eig", -0.5, "must be >= 0 or none"),
    ("icp.weak_rel_eig", NAN, "must be finite"),
    ("icp.unobservable_variance", 0.0, "must be > 0"),
    ("icp.unobservable_variance", INF, "must be finite"),
    ("icp.map_voxel_m", 0.0, "must be > 0"),
    ("icp.novelty_distance_m", -0.05, "must be > 0"),
    ("icp.novelty_fraction", 1.5, "must be in [0, 1]"),
    ("icp.novelty_fraction", -0.1, "must be in [0, 1]"),
    ("icp.sigma_mu_x_mps", -0.02, "must be >= 0"),
    ("icp.sigma_omega_z_radps", NAN, "must be finite"),
    ("icp.sigma_omega_z_radps", -0.05, "must be >= 0"),
    ("icp.off_axis_ratio", -1.0, "must be >= 0"),
    ("icp.odometry_rate_hz", 0.0, "must be > 0"),
    ("icp.cv_sigma_omega_radps", -0.5, "must be >= 0"),
    ("icp.cv_sigma_mu_mps", INF, "must be finite"),
    ("icp.kappa1_counts_per_m", 0.0, "must be > 0"),
    ("icp.kappa2_track_m", -0.44, "must be > 0"),
    ("icp.wheel_signs", [1, 0], "expected 2 values, each 1 or -1"),
    ("icp.transition", "euler", "expected 'expm' or 'first_order'"),
    ("odometry", "gps", "expected 'auto', 'wheel_encoders', 'odom' or 'none'"),
    ("use_imu_gyro", "yes", "true"),
    ("prealign", "both", "expected 'shared' or 'per_filter'"),
    ("initial_sigma_rot_rad", 0.0, "must be > 0"),
    ("initial_sigma_yaw_rad", -0.02, "must be > 0"),
    ("initial_sigma_pos_m", NAN, "must be finite"),
    ("initial_yaw_error_deg", 181.0, "must be in [-180, 180]"),
    ("initial_yaw_error_deg", NAN, "must be finite"),
    ("initial_position_error_m", (0.0, NAN, 0.0), "3 finite numbers"),
    ("initial_position_error_m", (0.0, 0.0), "3"),
    ("initial_pose_xyz_rpy", (0.0,) * 5 + (INF,), "6 finite numbers"),
    ("initial_pose_xyz_rpy", (0.0,) * 7, "6"),
    ("camera_xyz_rpy", (0.0,) * 5, "6"),
    ("camera_xyz_rpy", (NAN,) * 6, "6 finite numbers"),
    ("imu_xyz_rpy", (0.0,) * 3, "6"),
    ("camera_extrinsic", "urdf", "expected 'auto', 'tf' or 'config'"),
    ("camera_intrinsics", (525.0, 525.0, 319.5), "4"),
    ("camera_intrinsics", (525.0, -1.0, 319.5, 239.5), "fx and fy must be > 0"),
    ("body_frame", "", "must be a non-empty string"),
    ("body_frame", "   ", "must be a non-empty string"),
    ("aggregate_map", "sometimes", "expected 'auto', 'always' or 'never'"),
    ("yaw_search_sigma_deg", -10.0, "must be >= 0 or none"),
    ("yaw_search_step_deg", 0.0, "must be in (0, 180]"),
    ("yaw_search_step_deg", 200.0, "must be in (0, 180]"),
    ("innovation_gate", 1.0, "must be in (0, 1)"),
    ("seed", -1, "must be >= 0"),
    ("scan_workers", 2, "expected 0 or 1"),
    ("scan_workers", -1, "expected 0 or 1"),
]

# Boundary (or otherwise extreme but meaningful) values that must be accepted: the tested key
# first, then any key it needs changed along with it.
GOOD: list[dict[str, Any]] = [
    {"icp.n_pairs": 1, "icp.min_pairs": 1, "icp.n_buckets": 1},
    {"icp.n_buckets": 3000},
    {"icp.sampling": "uniform"},
    {"icp.candidate_factor": 1},
    {"icp.edge_jump_rel": 0.0},
    {"icp.edge_jump_abs_m": 0.0},
    {"icp.edge_radius_px": 0},
    {"icp.edge_radius_px": 100},
    {"icp.normal_radius_px": 1, "icp.normal_min_points": 9},
    {"icp.normal_radius_px": 100},
    {"icp.normal_radius_px": None, "icp.edge_radius_px": None},  # scaled to the focal length
    {"icp.normal_min_points": 3},
    {"icp.normal_min_points": 49},
    {"icp.min_range_m": 0.0},
    {"icp.max_range_m": 0.31},
    {"icp.reject_distance_m": 1e-3},
    {"icp.reject_normal_angle_deg": 90.0},
    {"icp.reject_normal_angle_deg": 1e-3},
    {"icp.max_iterations": 1},
    {"icp.stop_rotation_rad": None},
    {"icp.stop_rotation_rad": 1e-12},
    {"icp.stop_translation_m": None},
    {"icp.min_pairs": 1},
    {"icp.min_pairs": 3000},
    {"icp.kdtree_workers": -1},
    {"icp.kdtree_workers": 1},
    {"icp.kdtree_workers": 1024},
    {"icp.covariance_method": "eq14"},
    {"icp.delta_m": 1e-2},
    {"icp.sigma_m": 1e-9},
    {"icp.depth_noise_per_m": 2.5e-3, "icp.covariance_method": "sensor"},
    {"icp.map_error_m": 0.0},
    {"icp.degeneracy_rel_eig": 0.0},
    {"icp.degeneracy_rel_eig": 0.999},
    {"icp.weak_rel_eig": 0.0},
    {"icp.weak_rel_eig": None},
    {"icp.unobservable_variance": 1e12},
    {"icp.map_voxel_m": 1e-3},
    {"icp.novelty_distance_m": 1e-3},
    {"icp.novelty_fraction": 0.0},
    {"icp.novelty_fraction": 1.0},
    {"icp.sigma_mu_x_mps": 0.0},
    {"icp.sigma_omega_z_radps": 0.0},
    {"icp.off_axis_ratio": 0.0},
    {"icp.off_axis_ratio": 2.0},
    {"icp.odometry_rate_hz": 0.1},
    {"icp.cv_sigma_omega_radps": 0.0},
    {"icp.cv_sigma_mu_mps": 0.0},
    {"icp.kappa1_counts_per_m": 1.0},
    {"icp.kappa2_track_m": 0.01},
    {"icp.wheel_signs": (-1, 1)},
    {"icp.transition": "first_order"},
    {"odometry": "none"},
    {"use_imu_gyro": False},
    {"prealign": "per_filter"},
    {"initial_sigma_rot_rad": 1e-9},
    {"initial_sigma_yaw_rad": 3.2},
    {"initial_sigma_pos_m": 100.0},
    {"initial_yaw_error_deg": -180.0},
    {"initial_yaw_error_deg": 180.0},
    {"initial_position_error_m": (-1.0, 2.0, 0.5)},
    {"initial_pose_xyz_rpy": (1.0, -2.0, 0.0, 0.0, 0.0, 7.0)},
    {"camera_xyz_rpy": (0.1, 0, 0, 0, 0, 0)},
    {"imu_xyz_rpy": (0.0, 0, 0.1, 3.14159, 0, 0)},
    {"camera_extrinsic": "config"},
    {"camera_intrinsics": (525.0, 525.0, 319.5, 239.5)},
    {"body_frame": "base_footprint"},
    {"aggregate_map": "never"},
    {"yaw_search_sigma_deg": 0.0},
    {"yaw_search_sigma_deg": None},
    {"yaw_search_step_deg": 180.0},
    {"yaw_search_step_deg": 0.5},
    {"innovation_gate": 0.9999},
    {"seed": 0},
    {"seed": 2**64},
    {"scan_workers": 0},
]

ALL_KEYS = {f"icp.{f.name}" for f in dataclasses.fields(IcpConfig)} | {
    f.name for f in dataclasses.fields(IcpRunConfig) if f.name != "icp"}


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return out


def _construct(flat: dict[str, Any]) -> IcpRunConfig:
    """The config built directly (no config file in between)."""
    icp = {k[4:]: v for k, v in flat.items() if k.startswith("icp.")}
    run = {k: v for k, v in flat.items() if not k.startswith("icp.")}
    return IcpRunConfig(icp=IcpConfig(**icp), **run)


def test_the_tables_cover_every_field() -> None:
    assert {key for key, _, _ in BAD} == ALL_KEYS
    assert {next(iter(d)) for d in GOOD} == ALL_KEYS


@pytest.mark.parametrize("key,bad,fragment", BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_a_bad_value_is_refused_naming_its_key(key: str, bad: Any, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        _construct({key: bad})
    msg = str(info.value)
    assert fragment in msg and "\n" not in msg
    if fragment.split(":")[0] != "icp.max_range_m":  # a cross-field rule names the other key
        assert msg.startswith(f"{key}: ")


@pytest.mark.parametrize("key,bad,fragment", BAD, ids=[f"{k}={v!r}" for k, v, _ in BAD])
def test_a_bad_value_in_a_file_names_the_file_and_the_key(key: str, bad: Any, fragment: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_config(IcpRunConfig, Overrides(_nest({key: bad}), source="my.yaml"))
    msg = str(info.value)
    assert msg.startswith("my.yaml: key '") and "\n" not in msg
    assert f"'{key}'" in msg or key in fragment
    reason = fragment.split(": ", 1)[-1]  # a cross-field fragment starts with the other key
    has_nan = any(isinstance(v, float) and math.isnan(v)
                  for v in (bad if isinstance(bad, tuple) else (bad,)))
    assert reason in msg or (has_nan and "must be finite, got nan" in msg)  # NaN: refused on reading


@pytest.mark.parametrize("flat", GOOD, ids=[",".join(f"{k}={v!r}" for k, v in d.items()) for d in GOOD])
def test_a_boundary_value_is_accepted(flat: dict[str, Any]) -> None:
    cfg = _construct(flat)
    via_file = build_config(IcpRunConfig, Overrides(_nest(flat), source="my.yaml"))
    assert via_file == cfg
    for key, value in flat.items():
        node: Any = cfg
        for part in key.split("."):
            node = getattr(node, part)
        assert node == value


@pytest.mark.parametrize("field,value,fragment", [
    ("n_pairs", 2.5, "icp.n_pairs: must be an integer, got 2.5"),
    ("n_pairs", True, "icp.n_pairs: must be an integer, got True"),
    ("delta_m", "0.01", "icp.delta_m: must be a number, got '0.01'"),
    ("delta_m", 10**400, "icp.delta_m: must be finite"),
    ("weak_rel_eig", "none", "icp.weak_rel_eig: must be a number or none"),
    ("sampling", 1, "icp.sampling: expected 'normal_space' or 'uniform', got 1"),
])
def test_a_value_of_the_wrong_type_is_refused_when_built_directly(field: str, value: Any, fragment: str) -> None:
    with pytest.raises(ConfigError, match="^" + fragment.replace("(", r"\(").replace(")", r"\)")):
        IcpConfig(**{field: value})


def test_run_config_type_checks() -> None:
    with pytest.raises(ConfigError, match=r"^seed: must be an integer, got 1\.5"):
        IcpRunConfig(seed=1.5)
    with pytest.raises(ConfigError, match="^icp: expected a table"):
        IcpRunConfig(icp={"n_pairs": 3})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="^scan_workers: expected 0 or 1, got True"):
        IcpRunConfig(scan_workers=True)
    assert IcpRunConfig(seed=np.int64(3)).seed == 3  # NumPy integers are integers


def test_defaults_and_presets_are_valid_and_unchanged() -> None:
    assert IcpRunConfig() == IcpRunConfig(icp=IcpConfig())
    assert IcpRunConfig.paper().icp == IcpConfig.paper()
    assert IcpConfig().replace(n_pairs=500).n_pairs == 500
    with pytest.raises(ConfigError, match="icp.n_pairs: must be >= 1"):
        IcpConfig().replace(n_pairs=0)
