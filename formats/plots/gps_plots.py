"""Figures of ``scanloc run --pipeline gps-slam``: errors with their ±2σ bounds, the path over the
ENU plane with the fixes and the GPS outages, the filter's biases.

Inputs are plain arrays (times in s from the run start, ENU metres) so this module needs nothing
from ``pipelines``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from formats.plots.common import GT_STYLE, plt, save_figure, thin

AXES = ("east", "north", "up")
OUTAGE_STYLE = {"color": "orange", "alpha": 0.18, "linewidth": 0}


def _broken(t: np.ndarray, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    """Insert NaN where samples are more than 5 median periods apart (no line across a gap)."""
    if len(t) < 3:
        return (t, *ys)
    gaps = np.flatnonzero(np.diff(t) > 5 * np.median(np.diff(t))) + 1
    return (np.insert(t.astype(float), gaps, np.nan),
            *(np.insert(y.astype(float), gaps, np.nan, axis=0) for y in ys))


def _shade(ax: plt.Axes, outages_s: Sequence[tuple[float, float]], label: bool) -> None:
    for k, (a, b) in enumerate(outages_s):
        ax.axvspan(a, b, label="GPS outage" if label and k == 0 else None, **OUTAGE_STYLE)


def plot_position_errors(out: Path, series: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                         outages_s: Sequence[tuple[float, float]] = (),
                         formats: tuple[str, ...] = ("png",)) -> list[Path]:
    """East / north / up position error against time with ±2σ bounds (``position_errors``).

    Args:
        series: name -> (``(N,)`` time s, ``(N, 3)`` error estimate − truth m, ``(N, 3)`` 1σ m).
        outages_s: GPS outage windows (start, end) s, shaded.
    """
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for c, (name, (t, err, sig)) in enumerate(series.items()):
        sl = thin(len(t))
        t, err, sig = _broken(t[sl], err[sl], sig[sl])
        sl = slice(None)
        color = f"C{c}"
        for k, ax in enumerate(axes):
            ax.plot(t[sl], err[sl, k], color=color, linewidth=0.9, label=f"{name} error")
            ax.fill_between(t[sl], -2 * sig[sl, k], 2 * sig[sl, k], color=color, alpha=0.15,
                            linewidth=0, label=f"{name} ±2σ")
    for k, ax in enumerate(axes):
        _shade(ax, outages_s, label=k == 0)
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_ylabel(f"{AXES[k]} error [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small", ncol=2)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("position error against the ground truth, with ±2σ bounds")
    return save_figure(fig, out / "position_errors", formats)


def plot_enu_path(out: Path, tracks: Mapping[str, np.ndarray], fixes: np.ndarray,
                  dropped: np.ndarray, truth: np.ndarray | None,
                  formats: tuple[str, ...] = ("png",)) -> list[Path]:
    """The path over the ENU plane (``path_enu``): each track, the fixes used, the fixes dropped
    in outage windows, and the ground truth dashed.

    Args:
        tracks: name -> ``(N, 2)`` east, north m. fixes / dropped: ``(M, 2)``. truth: ``(K, 2)``.
    """
    fig, ax = plt.subplots(figsize=(8, 8))
    if truth is not None and len(truth):
        sl = thin(len(truth))
        ax.plot(truth[sl, 0], truth[sl, 1], **GT_STYLE)
    if len(fixes):
        sl = thin(len(fixes))
        ax.scatter(fixes[sl, 0], fixes[sl, 1], s=4, color="grey", alpha=0.6, label="GPS fixes")
    if len(dropped):
        sl = thin(len(dropped))
        ax.scatter(dropped[sl, 0], dropped[sl, 1], s=6, color="orange", alpha=0.8,
                   label="fixes dropped (outage)")
    for c, (name, xy) in enumerate(tracks.items()):
        sl = thin(len(xy))
        ax.plot(xy[sl, 0], xy[sl, 1], color=f"C{c}", linewidth=1.2, label=name)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("path in the local ENU frame")
    return save_figure(fig, out / "path_enu", formats)


def plot_biases(out: Path, t_s: np.ndarray, biases: Mapping[str, tuple[np.ndarray, np.ndarray, str]],
                outages_s: Sequence[tuple[float, float]] = (),
                formats: tuple[str, ...] = ("png",)) -> list[Path]:
    """The filter's estimated biases against time, each with its ±2σ band (``biases``).

    Args:
        biases: label -> (``(N, 3)`` estimate, ``(N, 3)`` 1σ, unit), one panel each.
    """
    fig, axes = plt.subplots(len(biases), 1, figsize=(9, 2.6 * len(biases)), sharex=True,
                             squeeze=False)
    sl = thin(len(t_s))
    for ax, (label, (b, sig, unit)) in zip(axes[:, 0], biases.items()):
        for k, axis in enumerate(("x", "y", "z") if "GPS" not in label else AXES):
            ax.plot(t_s[sl], b[sl, k], color=f"C{k}", linewidth=1.0, label=axis)
            ax.fill_between(t_s[sl], b[sl, k] - 2 * sig[sl, k], b[sl, k] + 2 * sig[sl, k],
                            color=f"C{k}", alpha=0.12, linewidth=0)
        _shade(ax, outages_s, label=False)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small", ncol=3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("estimated biases (±2σ shaded)")
    return save_figure(fig, out / "biases", formats)
