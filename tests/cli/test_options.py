"""Shared log options: ``--topic ROLE=/name``, ``--time-source``, ``--skip-bad``."""

from __future__ import annotations

from typing import Any

import click
import numpy as np
import pytest
from click.testing import CliRunner

from formats import records as r
from formats.logreader import open_log
from formats.logwriter import LogWriter
from scanloc_cli.options import log_options, open_log_kwargs, parse_topic_overrides

S = 1_000_000_000


@click.command()
@log_options
def probe(**params: Any) -> None:
    """Echo what a command sees: the open_log keyword arguments."""
    click.echo(repr(sorted(open_log_kwargs(params).items())))


def _invoke(*args: str) -> click.testing.Result:
    return CliRunner().invoke(probe, list(args))


def test_defaults():
    res = _invoke()
    assert res.exit_code == 0, res.output
    assert res.output.strip() == repr([("skip_bad", False), ("time_source", "header"),
                                       ("topic_overrides", {})])


def test_every_option_reaches_open_log_kwargs():
    res = _invoke("--topic", "odom=/wheel/odom", "--topic", " imu = /imu/data ",
                  "--time-source", "log", "--skip-bad")
    assert res.exit_code == 0, res.output
    assert res.output.strip() == repr([
        ("skip_bad", True), ("time_source", "log"),
        ("topic_overrides", {"odom": "/wheel/odom", "imu": "/imu/data"})])


@pytest.mark.parametrize("value", ["odom", "=/odom", "odom=", "odom= "])
def test_bad_topic_syntax_is_a_usage_error(value):
    res = _invoke("--topic", value)
    assert res.exit_code == 2
    assert f"{value!r}: expected ROLE=/topic" in res.output


def test_role_twice():
    res = _invoke("--topic", "odom=/a", "--topic", "odom=/b")
    assert res.exit_code == 2 and "role 'odom' given twice (/a, /b)" in res.output
    assert _invoke("--topic", "odom=/a", "--topic", "odom=/a").exit_code == 0  # same topic


def test_time_source_choice():
    res = _invoke("--time-source", "wall")
    assert res.exit_code == 2 and "'wall' is not one of 'header', 'log'" in res.output


def test_parse_topic_overrides_direct():
    assert parse_topic_overrides(None, None, ()) == {}
    assert parse_topic_overrides(None, None, ("gps=/fix", "scan=/a=b")) == \
        {"gps": "/fix", "scan": "/a=b"}  # only the first '=' splits
    with pytest.raises(click.BadParameter, match="expected ROLE=/topic"):
        parse_topic_overrides(None, None, ("gps",))


def test_open_log_kwargs_drive_the_reader(tmp_path):
    """--time-source log and --skip-bad change what open_log delivers."""
    path = tmp_path / "p.mcap"
    q = np.array([0, 0, 0, 1.0])
    with LogWriter(path) as w:  # header stamps 1, 2, 3 s (NaN at #1), log times 10, 20, 30 s
        for i in range(3):
            x = float("nan") if i == 1 else 0.0
            w.write("/mocap/pose", r.Pose(r.Header((i + 1) * S, "world"),
                                          np.array([x, 0, 0]), q), (i + 1) * 10 * S)
    parsed = {"topic_overrides": parse_topic_overrides(None, None, ("ground_truth=/mocap/pose",)),
              "time_source": "log", "skip_bad": True}
    with open_log(path, **open_log_kwargs(parsed)) as log:
        roles = log.resolve_roles(["ground_truth"])
        assert [m.t_ns for m in log.messages(roles)] == [10 * S, 30 * S]
        assert log.stats["/mocap/pose"].bad == 1
