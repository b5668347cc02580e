"""Log reading speed and memory: ``open_log(...).messages(...)`` over simulated Kinect logs.

Usage: ``python benchmarks/reader.py [--durations 10,60] [--depth-size 160x120]
[--kinds mcap,ros1,ros2-mcap,ros2-sqlite3] [--out bench_out/reader.json]``.

For every container kind (plain MCAP, ROS 1 bag, ROS 2 bag with MCAP storage, ROS 2 bag
with sqlite3 storage) and every log length, writes a ``kinect-line`` log with
:class:`formats.logwriter.LogWriter` (the robot stands still after its 1.8 m drive, so
any length works), then reads every topic in a fresh interpreter twice: once timed
(messages/s, MB/s of log on disk, peak RSS from ``resource``, RSS growth while
iterating sampled with psutil when it is installed) and once under ``tracemalloc`` (peak
Python allocations, and what the open log holds before iterating). Memory that does not
grow from the short to the long log shows the reader streams. Prints a table and writes
the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

KINDS: dict[str, tuple[str, dict[str, str], str]] = {  # kind -> (fmt, LogWriter kwargs, name)
    "mcap": ("mcap", {}, "kinect.mcap"),
    "ros1": ("ros1", {}, "kinect.bag"),
    "ros2-mcap": ("ros2", {"ros2_storage": "mcap"}, "kinect_mcap"),
    "ros2-sqlite3": ("ros2", {"ros2_storage": "sqlite3"}, "kinect_db3"),
}


def _peak_rss_mb() -> float | None:
    """Peak resident set size of this process in MiB (``None`` where unavailable)."""
    try:
        import resource
    except ImportError:  # not on Windows
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20  # KiB on Linux


def _rss_now_mb() -> float | None:
    """Current resident set size in MiB via psutil when installed (``None`` otherwise)."""
    try:
        import psutil
    except ImportError:
        return None
    return psutil.Process().memory_info().rss / 2**20


def _size_bytes(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def write_log(path: Path, kind: str, duration_s: float, depth_size: str, seed: int) -> int:
    """Write a ``kinect-line`` log; returns the number of messages."""
    from formats.logwriter import LogWriter
    from pipelines.simulation.scenarios import get_scenario

    fmt, kwargs, _ = KINDS[kind]
    sim = get_scenario("kinect-line").make(seed, duration_s, depth_size=depth_size)
    n = 0
    with LogWriter(path, fmt, **kwargs) as w:  # type: ignore[arg-type]
        for topic, t_ns, record in sim.messages:
            w.write(topic, record, t_ns)
            n += 1
    return n


def measure(path: Path, trace: bool) -> dict[str, Any]:
    """Read every topic of ``path`` once; runs in a fresh interpreter (see ``--measure``)."""
    from formats.logreader import open_log

    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    n = 0
    with open_log(path) as log:
        roles = {t.name: t.name for t in log.topics}
        rss_start = rss_high = _rss_now_mb()
        # what opening holds (container indexes: ROS 1 bags keep one entry per message)
        after_open = tracemalloc.get_traced_memory()[0] if trace else 0
        for _ in log.messages(roles):
            n += 1
            if rss_high is not None and n % 20 == 0:
                rss_high = max(rss_high, _rss_now_mb() or 0.0)
    seconds = time.perf_counter() - t0
    out: dict[str, Any] = {"messages": n, "seconds": seconds, "rss_start_mb": rss_start,
                           "rss_high_mb": rss_high, "max_rss_mb": _peak_rss_mb()}
    if trace:
        out["tracemalloc_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
        out["tracemalloc_open_mb"] = after_open / 2**20
        tracemalloc.stop()
    return out


def _child(path: Path, trace: bool) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--measure", str(path)] + (["--trace"] if trace else [])
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout)


def run(kinds: list[str], durations: list[float], depth_size: str, seed: int,
        work: Path) -> list[dict[str, Any]]:
    rows = []
    for kind in kinds:
        name = KINDS[kind][2]
        for duration in durations:
            path = work / f"{duration:g}s" / name
            written = write_log(path, kind, duration, depth_size, seed)
            timed, traced = _child(path, False), _child(path, True)
            size = _size_bytes(path)
            rows.append({
                "kind": kind, "duration_s": duration, "depth_size": depth_size,
                "messages": timed["messages"], "written": written, "log_mb": size / 2**20,
                "read_s": timed["seconds"],
                "messages_per_s": timed["messages"] / timed["seconds"],
                "mb_per_s": size / 2**20 / timed["seconds"],
                "rss_start_mb": timed["rss_start_mb"], "rss_high_mb": timed["rss_high_mb"],
                "max_rss_mb": timed["max_rss_mb"],
                "tracemalloc_peak_mb": traced["tracemalloc_peak_mb"],
                "tracemalloc_open_mb": traced["tracemalloc_open_mb"],
            })
    return rows


def _print(rows: list[dict[str, Any]]) -> None:
    head = ("kind", "length s", "msgs", "log MB", "msg/s", "MB/s", "maxRSS MB",
            "RSS growth MB", "py peak MB", "py open MB")
    print("  ".join(f"{h:>12}" for h in head))
    for r in rows:
        rss_gain = (r["rss_high_mb"] - r["rss_start_mb"]) if r["rss_start_mb"] else float("nan")
        vals = (r["kind"], f"{r['duration_s']:g}", str(r["messages"]), f"{r['log_mb']:.1f}",
                f"{r['messages_per_s']:.0f}", f"{r['mb_per_s']:.1f}",
                f"{r['max_rss_mb'] or float('nan'):.1f}", f"{rss_gain:.1f}",
                f"{r['tracemalloc_peak_mb']:.2f}", f"{r['tracemalloc_open_mb']:.2f}")
        print("  ".join(f"{v:>12}" for v in vals))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", default="10,60", help="log lengths in s, comma separated")
    ap.add_argument("--depth-size", default="160x120", help="Kinect depth resolution WxH")
    ap.add_argument("--kinds", default=",".join(KINDS), help="container kinds, comma separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench_out/reader.json", help="JSON output file")
    ap.add_argument("--measure", type=Path, help=argparse.SUPPRESS)  # child mode
    ap.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure is not None:
        print(json.dumps(measure(args.measure, args.trace)))
        return
    durations = [float(d) for d in args.durations.split(",")]
    with tempfile.TemporaryDirectory(prefix="scanloc-bench-") as work:
        rows = run(args.kinds.split(","), durations, args.depth_size, args.seed, Path(work))
    _print(rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": "reader", "python": sys.version.split()[0], "results": rows}
    out.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
