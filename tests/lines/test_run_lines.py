"""``scanloc run --pipeline lines`` end to end through the CLI: the paper's rotating-head laser on
``sample_logs/laser-lines.mcap`` and a short ``laser-building`` log of a fixed 180° scanner
written with the real writers, checked against their true segments; hostile scans."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from formats.logwriter import LogWriter
from formats.tum import read_tum
from pipelines.lines.outputs import EVENT_COLUMNS_DOC, TRACK_COLUMNS_DOC
from pipelines.lines.tracker import OPS, STATES
from pipelines.simulation import laser_building as lb
from scanloc_cli.main import cli

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample_logs" / "laser-lines.mcap"
BUILDING_S = 4.0


def scanloc(*args: Any) -> Any:
    return CliRunner().invoke(cli, [str(a) for a in args])


def write(path: Path, msgs: list[tuple[str, int, Any]], side: dict[str, Any] | None = None) -> Path:
    with LogWriter(path, "mcap") as w:
        for topic, t, rec in msgs:
            w.write(topic, rec, t)
    for suffix, doc in (side or {}).items():
        (path.parent / (path.stem + suffix)).write_text(json.dumps(doc))
    return path


def manifest(out: Path) -> dict[str, Any]:
    return json.loads((out / "manifest.json").read_text())


def _planar_run(tmp_path: Path, name: str, msgs: list[tuple[str, int, Any]],
                side: dict[str, Any]) -> dict[str, Any]:
    """``--preset planar`` on these messages written to NAME.mcap, out to ``tmp_path / "o"``
    (exit 0); its manifest."""
    log = write(tmp_path / f"{name}.mcap", msgs, side)
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    return manifest(tmp_path / "o")


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lines") / "paper"
    res = scanloc("run", SAMPLE, "--pipeline", "lines", "--csv", "--export-mcap", "--out", out)
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def building_msgs() -> tuple[list[tuple[str, int, Any]], dict[str, Any]]:
    log = lb.make(5, BUILDING_S)
    return list(log.messages), log.side_files


@pytest.fixture(scope="module")
def building_log(building_msgs, tmp_path_factory: pytest.TempPathFactory) -> Path:
    msgs, side = building_msgs
    return write(tmp_path_factory.mktemp("bld") / "building.mcap", msgs, side)


@pytest.fixture(scope="module")
def building_run(building_log: Path) -> Path:
    out = building_log.parent / "out"
    res = scanloc("run", building_log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", out)
    assert res.exit_code == 0, res.output
    return out


def test_every_output_is_written_and_listed(paper_run: Path) -> None:
    m = manifest(paper_run)
    assert m["pipeline"] == "lines" and m["status"] == "complete"
    present = sorted(str(p.relative_to(paper_run)) for p in paper_run.rglob("*") if p.is_file())
    assert sorted(m["outputs"]) == present
    for name in ("tracks.parquet", "tracks.csv", "events.csv", "segments_world.csv",
                 "segments_world.geojson", "scans.csv", "lines_score.json",
                 "result.mcap", "trajectory_odom.tum", "ground_truth.tum", "config.toml",
                 "plots/lines_map.png", "plots/lines_tracks.png", "plots/lines_events.png"):
        assert name in m["outputs"], name
    assert sum(n.startswith("plots/lines_scan_") for n in m["outputs"]) == 4
    # the head model from the log: joint angle, offsets from /tf_static
    g = m["sensor_geometry"]
    assert m["head"] == "joint" and m["odometry_source"] == "odom"
    assert g["l_m"] == pytest.approx(0.20) and g["r0_m"] == pytest.approx(math.hypot(0.04, 0.02))
    assert set(g["source"].values()) == {"tf"}


def test_parquet_csv_and_events_hold_the_documented_columns(paper_run: Path) -> None:
    import pandas as pd
    import pyarrow.parquet as pq

    table = pq.read_table(paper_run / "tracks.parquet")
    assert tuple(table.column_names) == TRACK_COLUMNS_DOC
    df = table.to_pandas()
    assert set(df.state) <= set(STATES) and "confirmed" in set(df.state)
    assert np.all(df.sigma_rho_m >= 0) and len(df) > 500
    csv = pd.read_csv(paper_run / "tracks.csv")
    assert tuple(csv.columns) == TRACK_COLUMNS_DOC and len(csv) == len(df)
    np.testing.assert_allclose(csv.rho_m, df.rho_m)
    ev = pd.read_csv(paper_run / "events.csv")
    assert tuple(ev.columns) == EVENT_COLUMNS_DOC
    assert set(ev.op) <= set(OPS) and {"add", "grow", "erode"} <= set(ev.op)
    m = manifest(paper_run)
    assert m["counts"]["events_add"] == int((ev.op == "add").sum())
    seg = pd.read_csv(paper_run / "segments_world.csv")
    assert len(seg) >= 5 and set(seg.feature_id) <= set(df.feature_id)
    gj = json.loads((paper_run / "segments_world.geojson").read_text())
    assert "not WGS-84" in gj["crs"]["properties"]["name"]
    assert sum(f["properties"]["kind"] == "segment" for f in gj["features"]) == len(seg)


def test_tracked_walls_match_the_truth(paper_run: Path) -> None:
    score = json.loads((paper_run / "lines_score.json").read_text())
    seg = {s["name"]: s for s in score["segments"]}
    # the walls and box faces seen near their normal: found, single and consistent
    for name in ("box0_face0", "wall_left", "box1_face3"):
        assert seg[name]["fraction_tracked"] > 0.85, (name, seg[name])
        assert seg[name]["rho_error_mean_m"] < 0.02
    assert seg["box0_face0"]["within_2sigma"] > 0.95 and seg["box0_face0"]["fragments_max"] == 1
    m = manifest(paper_run)
    assert m["lines_score"]["segments_tracked"] >= 5
    assert any(n.startswith("lines: ") for n in m["notes"])


def test_eval_scores_the_odometry_trajectory(paper_run: Path) -> None:
    res = scanloc("eval", paper_run, "--gt", paper_run / "ground_truth.tum")
    assert res.exit_code == 0, res.output


def test_export_mcap_holds_marker_arrays_and_scans(paper_run: Path) -> None:
    topics: dict[str, int] = {}
    marker = None
    with (paper_run / "result.mcap").open("rb") as f:
        for schema, channel, _, msg in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if schema.name == "visualization_msgs/msg/MarkerArray" and msg.markers[0].points:
                marker = msg
    n_scans = manifest(paper_run)["counts"]["scans"]
    assert topics["/scanloc/lines/scan"] == n_scans and topics["/tf"] == n_scans
    assert topics["/scanloc/lines/markers"] > 0.9 * n_scans
    assert topics["/scanloc/odom/pose"] == n_scans
    assert marker is not None and marker.markers[0].type == 5  # LINE_LIST
    assert marker.markers[0].header.frame_id == "odom" and len(marker.markers[0].points) % 2 == 0


def test_fixed_scanner_in_a_building(building_run: Path) -> None:
    m = manifest(building_run)
    assert m["head"] == "fixed" and m["status"] == "complete"
    g = m["sensor_geometry"]
    assert (g["l_m"], g["e_m"]) == pytest.approx((0.20, 0.05))
    assert g["yaw_rad"] == pytest.approx(math.radians(1.0))
    s = m["lines_score"]
    assert s["segments_tracked"] >= 8 and s["fraction_tracked"] > 0.8
    assert s["rho_error_mean_m"] < 0.03 and s["fragments_mean"] < 1.3
    # the scanner's own dropouts are NaN: counted, not fatal
    assert m["counts"]["ranges_nan"] > 0
    assert m["counts"]["samples_invalid"] >= m["counts"]["ranges_nan"]


def test_nan_ranges_run_and_are_counted(building_msgs, tmp_path: Path) -> None:
    msgs, side = building_msgs
    nan = 0
    out_msgs = []
    for topic, t, rec in msgs:
        if topic == "/scan":
            rg = np.array(rec.ranges, dtype=np.float32)
            rg[::23] = np.nan  # (every 5th would leave no 5 consecutive valid samples to bootstrap)
            nan += int(np.isnan(rg).sum())
            rec = dataclasses.replace(rec, ranges=rg)
        out_msgs.append((topic, t, rec))
    m = _planar_run(tmp_path, "nan", out_msgs, side)
    assert m["counts"]["ranges_nan"] == nan and m["lines_score"]["segments_tracked"] >= 5


def test_no_odometry_is_a_one_line_error_and_no_output(building_msgs, tmp_path: Path) -> None:
    msgs, _ = building_msgs
    log = write(tmp_path / "noodom.mcap", [m for m in msgs if m[0] != "/odom"])
    res = scanloc("run", log, "--pipeline", "lines", "--out", tmp_path / "o")
    assert res.exit_code == 2
    errors = [ln for ln in res.output.splitlines() if ln.startswith("scanloc: error")]
    assert len(errors) == 1 and "odometry" in errors[0] and "--topic odom=" in errors[0]
    assert not (tmp_path / "o").exists()


def test_a_bad_laserscan_is_a_data_error_or_skipped(building_msgs, tmp_path: Path) -> None:
    msgs, side = building_msgs
    bad, k = [], 0
    for topic, t, rec in msgs:
        if topic == "/scan":
            k += 1
            if k == 20:
                rec = dataclasses.replace(rec, angle_increment=0.0)
            elif k == 30:
                rec = dataclasses.replace(rec, intensities=rec.intensities[:-3])
        bad.append((topic, t, rec))
    log = write(tmp_path / "bad.mcap", bad, side)
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code != 0 and "angle_increment" in res.output and "Traceback" not in res.output
    assert manifest(tmp_path / "o")["status"] == "partial"
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--skip-bad",
                  "--out", tmp_path / "s")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "s")
    assert m["counts"]["scans"] == k - 2
    assert m["topics"]["/scan"]["bad"] == 2


def test_config_documents_both_sensors() -> None:
    res = scanloc("config", "show", "lines", "--preset", "planar")
    assert res.exit_code == 0 and 'head = "fixed"' in res.output and "[tracker]" in res.output
    res = scanloc("config", "show", "lines", "--set", "plot_scans=[1,2]", "--set",
                  "sensor_yaw_rad=0.1")
    assert res.exit_code == 0 and "plot_scans = [1, 2]" in res.output
    res = scanloc("config", "show", "lines", "--set", "plot_scans=[-1]")
    assert res.exit_code == 2 and "plot_scans" in res.output


def test_scan_without_time_increment_is_taken_as_simultaneous(building_msgs,
                                                              tmp_path: Path) -> None:
    msgs, side = building_msgs
    flat = [(tp, t, dataclasses.replace(rec, time_increment=0.0) if tp == "/scan" else rec)
            for tp, t, rec in msgs if tp != "/tf_static"]
    log = write(tmp_path / "flat.mcap", flat, side)
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    notes = " ".join(manifest(tmp_path / "o")["notes"])
    assert "simultaneous" in notes and "assumed" in notes  # no TF: the scanner at base_link


def test_result_mcap_extra_streams_are_additive_and_ordered(tmp_path: Path) -> None:
    from formats.errors import DataError
    from formats.result_mcap import write_result_mcap

    traj = r_traj()
    write_result_mcap(tmp_path / "a.mcap", {"odom": traj})
    write_result_mcap(tmp_path / "b.mcap", {"odom": traj}, extra_streams=[])
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    t0 = int(traj.t_ns[0])
    good = [(t0, "/m", "visualization_msgs/msg/MarkerArray", {"markers": [{"ns": "x", "type": 5}]})]
    write_result_mcap(tmp_path / "c.mcap", {"odom": traj}, extra_streams=[good])
    with (tmp_path / "c.mcap").open("rb") as f:
        got = [(c.topic, m.markers[0].ns) for _, c, _, m in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/m"])]
    assert got == [("/m", "x")]
    back = good + [(t0 - 1, "/m", "visualization_msgs/msg/MarkerArray", {"markers": []})]
    with pytest.raises(DataError, match="goes back in time"):
        write_result_mcap(tmp_path / "d.mcap", {"odom": traj}, extra_streams=[back])
    assert not (tmp_path / "d.mcap").exists()


def r_traj() -> Any:
    from formats.records import Trajectory

    n = 5
    return Trajectory(t_ns=1_000_000_000 + np.arange(n) * 10_000_000, xyz=np.zeros((n, 3)),
                      quat_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), frame_id="odom")


def _sample_messages(roles: dict[str, str]) -> list[tuple[str, int, Any]]:
    """The sample log's messages of these roles, as ``(topic, t_ns, record)``."""
    from formats.logreader import open_log

    with open_log(SAMPLE) as log:
        return [(roles[m.role], m.t_ns, m.record) for m in log.messages(roles)]


def _run_variant(tmp_path: Path, msgs: list[tuple[str, int, Any]]) -> dict[str, Any]:
    """``scanloc run --pipeline lines`` on these messages (exit 0); its manifest."""
    out = tmp_path / "o"
    res = scanloc("run", write(tmp_path / "variant.mcap", msgs), "--pipeline", "lines",
                  "--no-plots", "--out", out)
    assert res.exit_code == 0, res.output
    return manifest(out)


def test_head_joint_missing_is_degraded_not_a_silent_fixed_scanner(tmp_path: Path) -> None:
    """The sample log without its head joint states: its TF breaks between the mount and the
    head, so the offsets are assumed — the run says so and is ``degraded``, not ``complete``."""
    msgs = _sample_messages({"scan": "/scan", "odom": "/odom", "ground_truth": "/mocap/pose",
                             "tf_static": "/tf_static"})
    m = _run_variant(tmp_path, msgs)
    assert m["head"] == "fixed" and m["status"] == "degraded"
    assert any("does not reach the scans' frame" in d and "disconnected" in d
               for d in m["degraded"])


def test_a_clockwise_scanner_with_a_negative_increment(tmp_path: Path) -> None:
    """Drivers of scanners that sweep clockwise publish angle_min > angle_max and a negative
    angle_increment: the run reads it as it is (the tracker follows the sweep's direction)
    and tracks the building as well as the counter-clockwise scanner of the fixture."""
    log = lb.make(5, BUILDING_S, clockwise=True)
    msgs = list(log.messages)
    scan = next(rec for topic, _, rec in msgs if topic == "/scan")
    assert scan.angle_increment < 0 and scan.angle_min > scan.angle_max
    path = write(tmp_path / "cw.mcap", msgs, log.side_files)
    res = scanloc("run", path, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    s = manifest(tmp_path / "o")["lines_score"]
    assert s["segments_tracked"] >= 8 and s["fraction_tracked"] > 0.8
    assert s["rho_error_mean_m"] < 0.03 and s["fragments_mean"] < 1.3


def _laser_rotated(msgs, quat_xyzw, mirror_scans: bool):
    """The log with the ``base_link -> laser`` rotation replaced (position kept) and, for a
    scanner turned over, each scan's angles given in its own (mirrored) frame."""
    from formats.records import TFMessage

    out = []
    for topic, t, rec in msgs:
        if topic == "/scan" and mirror_scans:
            rec = dataclasses.replace(rec, angle_min=-rec.angle_min, angle_max=-rec.angle_max,
                                      angle_increment=-rec.angle_increment)
        elif topic == "/tf_static":
            rec = TFMessage(tuple(
                dataclasses.replace(tr, quat_xyzw=np.asarray(quat_xyzw, dtype=float))
                if tr.child_frame_id == "laser" else tr for tr in rec.transforms))
        out.append((topic, t, rec))
    return out


def test_an_upside_down_scanner_is_read_through_its_tf(tmp_path: Path) -> None:
    """A scanner mounted upside down (TF rolls ``laser`` by π) sweeps counter-clockwise in its
    own frame and clockwise in ``base_link``. Read through TF it gives exactly what the same
    beams give published clockwise in an upright frame; taken as upright (the override) it
    tracks a mirrored world."""
    log = lb.make(5, BUILDING_S, clockwise=True)
    msgs = list(log.messages)
    cw = write(tmp_path / "cw.mcap", msgs, log.side_files)
    yaw = math.radians(1.0)  # the scenario's laser_yaw_deg
    flipped = _laser_rotated(msgs, [math.cos(yaw / 2), math.sin(yaw / 2), 0.0, 0.0], True)
    ud = write(tmp_path / "ud.mcap", flipped, log.side_files)
    runs = {}
    for name, path, extra in (("cw", cw, []), ("ud", ud, []),
                              ("ud_upright", ud, ["--set", "sensor_upside_down=false"])):
        res = scanloc("run", path, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                      "--export-mcap", *extra, "--out", tmp_path / name)
        assert res.exit_code == 0, res.output
        runs[name] = manifest(tmp_path / name)
    assert runs["ud"]["sensor_geometry"]["upside_down"] is True
    assert any("upside down" in n for n in runs["ud"]["notes"])
    assert runs["ud"]["lines_score"] == runs["cw"]["lines_score"]
    assert runs["ud_upright"]["lines_score"]["fraction_tracked"] < \
        0.75 * runs["ud"]["lines_score"]["fraction_tracked"]
    # the exported TF carries the roll, so a viewer draws the raw scans where they were
    with open(tmp_path / "ud" / "result.mcap", "rb") as f:
        dec = DecoderFactory()
        for schema, channel, message in make_reader(f).iter_messages(topics=["/tf"]):
            tf = dec.decoder_for(channel.message_encoding, schema)(message.data)
            laser = [t for t in tf.transforms if t.child_frame_id == "laser"][0]
            q = laser.transform.rotation
            assert (q.x, q.y, q.z, q.w) == pytest.approx((math.cos(yaw / 2), math.sin(yaw / 2),
                                                           0.0, 0.0))
            break


def test_a_tilted_scan_plane_is_degraded(building_msgs, tmp_path: Path) -> None:
    msgs, side = building_msgs
    pitch = math.radians(20.0)
    log = write(tmp_path / "tilt.mcap",
                _laser_rotated(msgs, [0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)], False),
                side)
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    assert m["status"] == "degraded"
    assert any("tilted 20.0°" in d for d in m["degraded"])


@pytest.mark.parametrize(("quat_xyzw", "said"), [
    ([math.sin(math.radians(10.0)), 0.0, 0.0, math.cos(math.radians(10.0))], "tilted 20.0°"),
    ([1.0, 0.0, 0.0, 0.0], "upside down"),
])
def test_a_head_laser_tilted_or_turned_over_is_degraded(tmp_path: Path, quat_xyzw, said) -> None:
    """The sample log (rotating head, read from its joint states) with ``sensor_head -> laser``
    rolled 20° or 180°: the planar head model does not hold, and the run says so."""
    from formats.records import TFMessage

    msgs = _sample_messages({"scan": "/scan", "odom": "/odom", "ground_truth": "/mocap/pose",
                             "tf_static": "/tf_static", "head_joints": "/sensor_head/joint_states"})
    msgs = [(topic, t, TFMessage(tuple(
        dataclasses.replace(tr, quat_xyzw=np.asarray(quat_xyzw, dtype=float))
        if tr.child_frame_id == "laser" else tr for tr in rec.transforms)))
        if topic == "/tf_static" else (topic, t, rec) for topic, t, rec in msgs]
    m = _run_variant(tmp_path, msgs)
    assert m["head"] == "joint" and m["status"] == "degraded"
    assert [d for d in m["degraded"] if said in d and "laser" in d], m["degraded"]


def test_a_fixed_scanner_s_intensities_are_not_read_as_the_paper_s_detector_signal(
        building_log: Path, building_run: Path, paper_run: Path) -> None:
    """``tracker.range_sigma = "auto"``: an ordinary 2-D scanner (head ``fixed``) gets the fixed
    σ whatever units its driver's intensities are in — the default run on the building log is
    the ``planar`` preset's run, with a note — while the paper's head-mounted laser keeps the
    intensity calibration of Appendix B."""
    import pyarrow.parquet as pq

    out = building_log.parent / "default"
    res = scanloc("run", building_log, "--pipeline", "lines", "--no-plots", "--out", out)
    assert res.exit_code == 0, res.output
    m = manifest(out)
    assert m["head"] == "fixed" and any("intensities are in the driver's units" in n
                                        for n in m["notes"])
    ours = pq.read_table(out / "tracks.parquet").to_pandas()
    planar = pq.read_table(building_run / "tracks.parquet").to_pandas()
    assert len(ours) > 100 and ours.equals(planar)
    assert not any("driver's units" in n for n in manifest(paper_run)["notes"])


def test_odometry_that_fills_only_its_pose_gets_its_twist_from_the_poses(
        tmp_path: Path, paper_run: Path) -> None:
    """The sample log's Odometry with every twist zeroed (a publisher that fills only the
    pose): the twist comes from consecutive poses, and the dead-reckoned path and the tracked
    walls are those of the log with its twists, not a robot standing still."""
    import dataclasses

    roles = {"scan": "/scan", "odom": "/odom", "ground_truth": "/mocap/pose",
             "tf_static": "/tf_static", "head_joints": "/sensor_head/joint_states"}
    msgs = [(topic, t, dataclasses.replace(rec, linear=np.zeros(3), angular=np.zeros(3)))
            if topic == "/odom" else (topic, t, rec) for topic, t, rec in _sample_messages(roles)]
    segments = json.loads((REPO / "sample_logs" / "laser-lines.segments.json").read_text())
    log = write(tmp_path / "zero_twist.mcap", msgs, {".segments.json": segments})
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    n_odom = sum(topic == "/odom" for topic, _, _ in msgs)
    assert m["counts"]["odometry_twist_from_pose"] >= n_odom - 2
    assert any("all-zero twist while their pose moved" in n for n in m["notes"])
    ours = read_tum(tmp_path / "o" / "trajectory_odom.tum")
    ref = read_tum(paper_run / "trajectory_odom.tum")
    travelled = np.linalg.norm(np.diff(ref.xyz[:, :2], axis=0), axis=1).sum()
    assert travelled > 1.0 and np.abs(ours.xyz - ref.xyz).max() < 0.01 * travelled
    score = json.loads((tmp_path / "o" / "lines_score.json").read_text())
    ref_score = json.loads((paper_run / "lines_score.json").read_text())
    ours_s, ref_s = score["summary"], ref_score["summary"]
    assert ours_s["segments_tracked"] >= ref_s["segments_tracked"] - 1
    assert ours_s["within_2sigma"] > ref_s["within_2sigma"] - 0.05


def test_a_negative_time_increment_is_read_in_the_order_the_beams_were_taken(
        building_msgs, building_run: Path, tmp_path: Path) -> None:
    """The building log with each scan listed from its last beam (stamped at that beam,
    ``time_increment`` and ``angle_increment`` negated): read in the order taken, the run is
    the fixture's, beam for beam."""
    import pyarrow.parquet as pq

    msgs, side = building_msgs
    out_msgs = []
    for topic, t, rec in msgs:
        if topic == "/scan":
            n = rec.ranges.shape[0]
            t_last = rec.header.stamp_ns + int(round((n - 1) * rec.time_increment * 1e9))
            rec = dataclasses.replace(
                rec, header=dataclasses.replace(rec.header, stamp_ns=t_last),
                angle_min=rec.angle_min + (n - 1) * rec.angle_increment,
                angle_max=rec.angle_min, angle_increment=-rec.angle_increment,
                time_increment=-rec.time_increment, ranges=rec.ranges[::-1].copy(),
                intensities=rec.intensities[::-1].copy())
        out_msgs.append((topic, t, rec))
    m = _planar_run(tmp_path, "reversed", out_msgs, side)
    assert m["counts"]["scans_reversed_in_time"] == m["counts"]["scans"] > 0
    assert any("negative time_increment" in n for n in m["notes"])
    ours = pq.read_table(tmp_path / "o" / "tracks.parquet").to_pandas()
    ref = pq.read_table(building_run / "tracks.parquet").to_pandas()
    assert len(ours) > 100 and len(ours) == len(ref)
    for c in ("scan_index", "t_ns", "feature_id", "state"):  # the same tracks, event for event
        assert ours[c].equals(ref[c]), c
    # the beam angles round-trip through angle_min ± (n − 1) angle_increment (ulps), which the
    # filter carries through its thousands of updates to a few 1e-8: a micrometre bounds it
    np.testing.assert_allclose(ours.rho_m, ref.rho_m, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.phi_rad, ref.phi_rad, rtol=0, atol=1e-6)


def test_an_error_in_a_scan_processed_later_names_that_scan(building_log: Path, tmp_path: Path,
                                                             monkeypatch) -> None:
    """A scan waits for its odometry and is processed when a later message arrives: an error
    found then names the scan's topic and stamp, not the message being fed."""
    from formats.errors import DataError
    from pipelines.lines import runner as lr

    step = lr.LinesRun._step

    def failing(self, p):  # the 4th scan holds a value the pipeline cannot take
        if p.index == 3:
            raise DataError("a value no scanner gives")
        return step(self, p)

    monkeypatch.setattr(lr.LinesRun, "_step", failing)
    res = scanloc("run", building_log, "--pipeline", "lines", "--preset", "planar",
                  "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code == 3, res.output
    line = [ln for ln in res.output.splitlines() if ln.startswith("scanloc: error: ")][0]
    assert "topic /scan: the message stamped" in line and "a value no scanner gives" in line
    assert "/odom" not in line


def _mount_on_tf(msgs, yaw_of_t=None, rate_hz: float = 20.0):
    """The log with ``base_link -> laser`` moved from /tf_static to /tf (a ROS 1
    static_transform_publisher, or a recording without /tf_static), published at ``rate_hz``;
    ``yaw_of_t(t_s)`` adds a turn to it."""
    from formats.records import Header, TFMessage, Transform
    from pipelines.simulation.imu import quat_from_yaw

    static = next(rec for topic, _, rec in msgs if topic == "/tf_static").transforms[0]
    t0 = min(t for _, t, _ in msgs)
    t1 = max(t for _, t, _ in msgs)
    out = [(topic, t, rec) for topic, t, rec in msgs if topic != "/tf_static"]
    step = round(1e9 / rate_hz)
    x, y, z, w = np.asarray(static.quat_xyzw, dtype=float)
    yaw0 = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # the scenario's: yaw only
    for t in range(t0, t1 + step, step):
        q = quat_from_yaw(yaw0 + (yaw_of_t((t - t0) * 1e-9) if yaw_of_t is not None else 0.0))
        tr = Transform(Header(t, static.header.frame_id), static.child_frame_id,
                       static.translation, q)
        out.append(("/tf", t, TFMessage((tr,))))
    out.sort(key=lambda m: m[1])
    return out


def test_a_fixed_scanner_whose_mount_is_only_on_tf_is_a_fixed_scanner(building_msgs,
                                                                        tmp_path: Path) -> None:
    """Without a head frame in the chain, a ``base_link -> laser`` on /tf is the fixed
    scanner's mount (it had been read as a turning head: offsets lost, the intensity σ model,
    33 % within 2σ); with the default preset the run equals the /tf_static one under
    ``--preset planar``, and says where the mount came from."""
    msgs, side = building_msgs
    ref = _planar_run(tmp_path / "ref", "static", msgs, side)
    log = write(tmp_path / "tf.mcap", _mount_on_tf(msgs), side)
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    assert m["sensor_geometry"]["head"] == "fixed"
    assert m["sensor_geometry"]["yaw_rad"] == pytest.approx(math.radians(1.0), abs=1e-9)
    assert any("on /tf, not /tf_static" in n for n in m["notes"])
    assert m["lines_score"] == ref["lines_score"]
    assert m["status"] == "complete"


def test_a_mount_on_tf_that_turns_is_degraded(building_msgs, tmp_path: Path) -> None:
    msgs, side = building_msgs
    log = write(tmp_path / "turn.mcap", _mount_on_tf(msgs, lambda t: 0.05 * t), side)
    res = scanloc("run", log, "--pipeline", "lines", "--no-plots", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    assert m["status"] == "degraded"
    assert any("moved" in d and "head = tf" in d for d in m["degraded"])


def test_a_head_turning_on_tf_is_still_found_as_a_head(tmp_path: Path) -> None:
    """The paper's head with its angle published as the ``sensor_mount -> sensor_head``
    transform on /tf instead of a JointState: ``head = auto`` reads it as the turning head
    (the chain holds ``head_frame``), and tracks as the JointState run does."""
    from formats.records import Header, TFMessage, Transform
    from pipelines.simulation import laser as ll

    log = ll.make(4, 6.0)
    msgs = list(log.messages)
    joint = write(tmp_path / "joint.mcap", msgs, log.side_files)
    as_tf = []
    for topic, t, rec in msgs:
        if topic == "/sensor_head/joint_states":
            a = float(rec.position[0])
            q = np.array([0.0, 0.0, math.sin(a / 2), math.cos(a / 2)])
            rec = TFMessage((Transform(Header(t, "sensor_mount"), "sensor_head", np.zeros(3), q),))
            topic = "/tf"
        as_tf.append((topic, t, rec))
    tf = write(tmp_path / "tf.mcap", as_tf, log.side_files)
    runs = {}
    for name, path in (("joint", joint), ("tf", tf)):
        res = scanloc("run", path, "--pipeline", "lines", "--no-plots", "--out", tmp_path / name)
        assert res.exit_code == 0, res.output
        runs[name] = manifest(tmp_path / name)
    assert runs["joint"]["sensor_geometry"]["head"] == "joint"
    assert runs["tf"]["sensor_geometry"]["head"] == "tf"
    a, b = runs["joint"]["lines_score"], runs["tf"]["lines_score"]
    assert b["segments_tracked"] == a["segments_tracked"] == a["segments_visible"]
    assert b["within_2sigma"] == pytest.approx(a["within_2sigma"], abs=0.01)
    assert b["rho_error_mean_m"] == pytest.approx(a["rho_error_mean_m"], abs=1e-4)


def test_a_scanner_without_a_far_limit_runs(building_msgs, tmp_path: Path) -> None:
    """``range_max = +inf`` (pointcloud_to_laserscan's default 1.8e308 is +inf as float32) is a
    scanner without a far limit, not a bad message: the run tracks the building as with the
    finite limit (the simulated beams never reached it)."""
    msgs, side = building_msgs
    ref = _planar_run(tmp_path / "ref", "finite", msgs, side)
    inf = [(topic, t, dataclasses.replace(rec, range_max=math.inf) if topic == "/scan" else rec)
           for topic, t, rec in msgs]
    m = _planar_run(tmp_path / "inf", "inf", inf, side)
    assert m["topics"]["/scan"]["bad"] == 0
    assert m["counts"]["scans"] == ref["counts"]["scans"]
    assert m["lines_score"]["segments_tracked"] == ref["lines_score"]["segments_tracked"]
    assert m["lines_score"]["within_2sigma"] == pytest.approx(
        ref["lines_score"]["within_2sigma"], abs=0.02)


def test_skipped_bad_scans_are_logged_a_few_times_and_all_counted(building_msgs, tmp_path: Path,
                                                                    caplog) -> None:
    msgs, side = building_msgs
    bad = [(topic, t, dataclasses.replace(rec, range_min=math.nan) if topic == "/scan" and
            i % 2 else rec) for i, (topic, t, rec) in enumerate(msgs)]
    n_bad = sum(1 for i, (topic, _, _) in enumerate(msgs) if topic == "/scan" and i % 2)
    log = write(tmp_path / "bad.mcap", bad, side)
    res = CliRunner().invoke(cli, ["run", str(log), "--pipeline", "lines", "--preset", "planar",
                                   "--no-plots", "--skip-bad", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    said = [rec.getMessage() for rec in caplog.records
            if "skipped: LaserScan range_min is nan" in rec.getMessage()]
    assert len(said) == 5 and "later ones counted, not logged" in said[-1]
    assert manifest(tmp_path / "o")["topics"]["/scan"]["bad"] == n_bad > 5


def test_scans_stamped_back_in_time_are_said(building_msgs, tmp_path: Path) -> None:
    """A driver whose header stamps jump back (stamped on arrival, clock steps): the scans are
    taken in stamp order and a note counts the ones that start before the previous one ends."""
    msgs, side = building_msgs
    out, k = [], 0
    for topic, t, rec in msgs:
        if topic == "/scan":
            k += 1
            if k in (40, 80):
                rec = dataclasses.replace(rec, header=dataclasses.replace(
                    rec.header, stamp_ns=rec.header.stamp_ns - 20_000_000))
        out.append((topic, t, rec))
    m = _planar_run(tmp_path, "back", out, side)
    assert m["counts"]["scans_overlapping"] == 2
    assert any(n.startswith("2 scans started before the previous one ended") for n in m["notes"])


def test_a_scanner_without_tf_is_degraded_until_its_mount_is_given(building_msgs,
                                                                     tmp_path: Path) -> None:
    """No TF at all: the scanner is taken at the body origin facing forward, which for a
    scanner mounted backwards is a world turned by π, so the run says it is a guess
    (degraded); giving the mount as config keys makes it complete again."""
    msgs, side = building_msgs
    bare = [m for m in msgs if m[0] != "/tf_static"]
    log = write(tmp_path / "bare.mcap", bare, side)
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    assert m["status"] == "degraded"
    assert any(d.startswith("the log has no TF and the config no sensor_l_m, sensor_e_m, "
                            "sensor_yaw_rad") for d in m["degraded"])
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--set", "sensor_l_m=0.2", "--set", "sensor_e_m=0.05",
                  "--set", f"sensor_yaw_rad={math.radians(1.0)}", "--out", tmp_path / "k")
    assert res.exit_code == 0, res.output
    assert manifest(tmp_path / "k")["status"] == "complete"


def test_the_intensity_model_without_intensities_says_its_fallback(building_msgs,
                                                                    tmp_path: Path) -> None:
    msgs, side = building_msgs
    none = [(topic, t, dataclasses.replace(rec, intensities=np.zeros(0, np.float32))
             if topic == "/scan" else rec) for topic, t, rec in msgs]
    log = write(tmp_path / "noint.mcap", none, side)
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--set", "tracker.range_sigma=intensity", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    assert any("range_sigma = intensity, but the scans carry no intensities: range σ 0.02 m"
               in n for n in manifest(tmp_path / "o")["notes"])


def test_a_still_scanner_without_odometry_runs_with_odometry_none(building_msgs,
                                                                   tmp_path: Path) -> None:
    """A scanner on a tripod: no odometry topic. The run stops naming ``odometry=none``; with
    it every scan is taken from one pose, the dead-reckoned pose stays at the origin with no
    covariance, and the walls seen are tracked where they are."""
    msgs, side = building_msgs
    first_scan = next(rec for topic, _, rec in msgs if topic == "/scan")
    first_pose = next(rec for topic, _, rec in msgs if topic == "/mocap/pose")
    still = []
    for topic, t, rec in msgs:
        if topic == "/odom":
            continue
        if topic == "/scan":
            rec = dataclasses.replace(first_scan, header=dataclasses.replace(
                first_scan.header, stamp_ns=rec.header.stamp_ns))
        elif topic == "/mocap/pose":
            rec = dataclasses.replace(first_pose, header=dataclasses.replace(
                first_pose.header, stamp_ns=rec.header.stamp_ns))
        still.append((topic, t, rec))
    log = write(tmp_path / "still.mcap", still, side)
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--out", tmp_path / "no")
    assert res.exit_code == 2 and "--set odometry=none" in res.output
    res = scanloc("run", log, "--pipeline", "lines", "--preset", "planar", "--no-plots",
                  "--set", "odometry=none", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    m = manifest(tmp_path / "o")
    assert m["odometry_source"] == "none" and m["status"] == "complete"
    odom = read_tum(tmp_path / "o" / "trajectory_odom.tum")
    assert len(odom) == m["counts"]["scans"] and np.all(odom.xyz == odom.xyz[0])
    s = m["lines_score"]
    assert s["segments_tracked"] >= 3 and s["rho_error_mean_m"] < 0.01
