"""Figures of ``scanloc run --pipeline icp`` in the style of the paper's Figures 2 and 3.

Inputs are plain arrays so this module needs nothing from ``pipelines``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from formats.plots.common import plt, save_figure

STATE = ("roll", "pitch", "yaw", "x", "y", "z")
GAIN_STATES = (2, 3, 4)  # the paper plots K[3..5, 3..5] (1-based): yaw, x, y


def plot_gains(out: Path, gains: Mapping[str, tuple[np.ndarray, np.ndarray]],
               formats: tuple[str, ...] = ("png", "pdf")) -> list[Path]:
    """3×3 panels ``K[i, j]`` for i, j in (yaw, x, y), one line per filter (``gains_yaw_x_y``).

    Args:
        gains: filter name -> (``(M,)`` time in s, ``(M, 6, 6)`` Kalman gains).
    """
    fig, axes = plt.subplots(3, 3, figsize=(10, 7.5), sharex=True)
    for a, i in enumerate(GAIN_STATES):
        for b, j in enumerate(GAIN_STATES):
            ax = axes[a, b]
            for name, (t_s, K) in gains.items():
                if K.shape[0]:
                    ax.plot(t_s, K[:, i, j], linewidth=1.0, label=name.upper())
            ax.set_title(f"K[{STATE[i]}, {STATE[j]}]", fontsize="small")
            ax.grid(True, alpha=0.3)
            if b == 0:
                ax.set_ylabel("gain [-]")
            if a == 2:
                ax.set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle("Kalman gains (rows: corrected state, columns: innovation); "
                 "MEKF position rows in the world frame")
    return save_figure(fig, out / "gains_yaw_x_y", formats)


def plot_icp_diagnostics(out: Path, t_s: np.ndarray, n_kept: np.ndarray, residual_m: np.ndarray,
                         sigma: np.ndarray, degenerate: np.ndarray,
                         formats: tuple[str, ...] = ("png", "pdf")) -> list[Path]:
    """Pairs kept, residual RMS and ICP 1σ per body axis against time (``icp_diagnostics``).

    Args:
        t_s: ``(M,)`` scan times, s. n_kept: pairs kept. residual_m: RMS point-to-plane residual.
        sigma: ``(M, 6)`` square roots of the ICP covariance diagonal (rad, m), body frame.
        degenerate: ``(M,)`` bool, scans with unobservable directions (shaded).
    """
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    axes[0].plot(t_s, n_kept, linewidth=1.0, color="C0")
    axes[0].set_ylabel("pairs kept [-]")
    axes[1].plot(t_s, residual_m * 1e3, linewidth=1.0, color="C1")
    axes[1].set_ylabel("residual RMS [mm]")
    for k, name in enumerate(STATE[:3]):
        axes[2].semilogy(t_s, np.degrees(sigma[:, k]), linewidth=1.0, label=name)
    axes[2].set_ylabel("ICP 1σ rotation [deg]")
    for k, name in enumerate(STATE[3:]):
        axes[3].semilogy(t_s, sigma[:, 3 + k] * 1e2, linewidth=1.0, label=name)
    axes[3].set_ylabel("ICP 1σ position [cm]")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if degenerate.any():
            ax.fill_between(t_s, 0, 1, where=degenerate, transform=ax.get_xaxis_transform(),
                            color="red", alpha=0.12, linewidth=0,
                            label="degenerate scan" if ax is axes[0] else None)
    if degenerate.any():
        axes[0].legend(loc="best", fontsize="small")
    axes[2].legend(loc="best", fontsize="small")
    axes[3].legend(loc="best", fontsize="small")
    fig.suptitle("ICP per scan (body-frame covariance)")
    return save_figure(fig, out / "icp_diagnostics", formats)
