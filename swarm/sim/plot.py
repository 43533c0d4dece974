"""The paper's Section VI figures as PNG; the only module that imports matplotlib (cli, lazily)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from swarm.core import law  # noqa: E402
from swarm.sim.result import SimResult  # noqa: E402

SNAPSHOTS_S = (0.0, 1.0, 16.0, 30.0, 50.0)


def _idx(t: np.ndarray, when: float) -> int:
    return int(np.argmin(np.abs(t - when)))


def _formation_lines(ax, P: np.ndarray, p0: np.ndarray, style: dict) -> None:
    n = P.shape[0]
    for i in range(n - 1):
        ax.plot(P[i:i + 2, 0], P[i:i + 2, 1], **style)
    for i in range(n):
        ax.plot([P[i, 0], p0[0]], [P[i, 1], p0[1]], **style)


def positions(res: SimResult, path: Path) -> None:
    tr = res.traj
    n = res.model.n
    fig, ax = plt.subplots(figsize=(9, 6))
    colors = plt.cm.tab10(np.arange(n))
    ax.plot(tr.p0[:, 0], tr.p0[:, 1], "k-", lw=1.5, label="target")
    for i in range(n):
        ax.plot(tr.p[:, i, 0], tr.p[:, i, 1], ":", color=colors[i], lw=1.2, label=f"agent {i + 1}")
    snaps = [s for s in SNAPSHOTS_S if s <= tr.t[-1] + 1e-9]
    for s in snaps:
        k = _idx(tr.t, s)
        _formation_lines(ax, tr.p[k], tr.p0[k], dict(color="tab:red", lw=0.8, alpha=0.7))
        ax.plot(tr.p[k, :, 0], tr.p[k, :, 1], "k.", ms=4)
        ax.annotate(f"{s:g} s", tr.p0[k], textcoords="offset points", xytext=(4, -12), fontsize=8)
    ax.plot(tr.p[0, :, 0], tr.p[0, :, 1], "rs", ms=7, label="initial")
    ax.plot(tr.p0[0, 0], tr.p0[0, 1], "rs", ms=7)
    ax.plot(tr.p[-1, :, 0], tr.p[-1, :, 1], "o", mfc="none", mec="green", ms=9, label="final")
    ax.plot(tr.p0[-1, 0], tr.p0[-1, 1], "o", mfc="none", mec="green", ms=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{res.model.scenario.name} ({res.mode}): positions at "
                 + ", ".join(f"{s:g}" for s in snaps) + " s")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    # zoomed inset of the first second, as in the paper
    k1 = _idx(tr.t, 1.0)
    ins = ax.inset_axes([0.38, 0.04, 0.28, 0.32])
    for i in range(n):
        ins.plot(tr.p[: k1 + 1, i, 0], tr.p[: k1 + 1, i, 1], "-", color=colors[i], lw=1)
    ins.plot(tr.p0[: k1 + 1, 0], tr.p0[: k1 + 1, 1], "k-", lw=1)
    _formation_lines(ins, tr.p[k1], tr.p0[k1], dict(color="tab:red", lw=0.6))
    ins.set_title("0-1 s", fontsize=7)
    ins.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def heading_errors(res: SimResult, path: Path) -> None:
    tr = res.traj
    bound = math.degrees(res.model.scenario.control.heading_error_bound_rad)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    e = np.degrees(tr.e_theta)
    for i in range(res.model.n):
        ax.plot(tr.t, e[:, i], lw=1.2, label=f"$e_{{\\theta_{i + 1}}}$")
    for sgn in (1, -1):
        ax.axhline(sgn * bound, color="red", ls="--", lw=1, label="bound" if sgn > 0 else None)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("heading error (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    ax.set_title("heading errors and the bound $\\bar e_\\theta$")
    k5 = _idx(tr.t, 5.0)
    ins = ax.inset_axes([0.5, 0.5, 0.45, 0.35])
    for i in range(res.model.n):
        ins.plot(tr.t[: k5 + 1], e[: k5 + 1, i], lw=1)
    ins.set_title("0-5 s", fontsize=7)
    ins.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def velocities(res: SimResult, path: Path) -> None:
    tr = res.traj
    vel = tr.v[..., None] * np.stack([np.cos(tr.theta), np.sin(tr.theta)], axis=-1)
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for k, (ax, lab) in enumerate(zip(axes, ("x", "y"))):
        for i in range(res.model.n):
            ax.plot(tr.t, vel[:, i, k], lw=1, label=f"agent {i + 1}")
        ax.plot(tr.t, tr.v0[:, k], "k--", lw=1.5, label="$v_0$")
        lo, hi = np.percentile(np.r_[vel[:, :, k].ravel(), tr.v0[:, k]], [2, 98])
        pad = 0.5 + 0.2 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f"velocity {lab} (m/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("agents' velocities against the target's $v_0$ (axes clipped to the "
                      "2-98 % range)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def formation_errors(res: SimResult, path: Path) -> None:
    tr = res.traj
    m = res.model
    e = tr.d - m.d_star[None, :]
    lower, upper = law.error_funnel(tr.t[:, None], m.edge_params)
    M = e.shape[1]
    cols = 3
    rows = math.ceil(M / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11, 2.6 * rows), sharex=True, squeeze=False)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= M:
            ax.axis("off")
            continue
        ax.plot(tr.t, e[:, k], "k-", lw=1.2, label="$e_{ij}$")
        ax.plot(tr.t, upper[:, k], "r-", lw=1, label="upper bound")
        ax.plot(tr.t, lower[:, k], "g-", lw=1, label="lower bound")
        ax.set_title(f"$e_{{{m.names[k].replace('_', '')}}}(t)$", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)", fontsize=8)
    fig.suptitle("formation errors and their prescribed-performance bounds (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(res: SimResult, out_dir: str | Path) -> list[Path]:
    """Write positions.png, heading_errors.png, velocities.png, formation_errors.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fn in (("positions", positions), ("heading_errors", heading_errors),
                     ("velocities", velocities), ("formation_errors", formation_errors)):
        p = out / f"{name}.png"
        fn(res, p)
        paths.append(p)
    return paths


def setpoint_comparison(t: np.ndarray, a: np.ndarray, b: np.ndarray, labels: tuple[str, str],
                        title: str, path: Path) -> None:
    """Two setpoint histories (S, 2) of (v m/s, w rad/s) against t (S,) s, one panel each,
    drawn as held between steps (the vehicle flies each setpoint until the next)."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for k, (ax, lab) in enumerate(zip(axes, ("forward speed v (m/s)", "turn rate w (deg/s)"))):
        scale = 1.0 if k == 0 else 180.0 / math.pi
        ax.plot(t, a[:, k] * scale, "k-", lw=1.2, label=labels[0], drawstyle="steps-post")
        ax.plot(t, b[:, k] * scale, "r--", lw=1.0, label=labels[1], drawstyle="steps-post")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t since the first recorded step (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def campaign(rows: list[dict], path: Path) -> None:
    """Histograms of a campaign's final distance errors and smallest hard margins."""
    fe = np.array([r.get("final_max_abs_distance_error_m") or np.nan for r in rows], float)
    mm = np.array([r.get("min_hard_margin_m") or np.nan for r in rows], float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].hist(np.log10(np.clip(fe[np.isfinite(fe)], 1e-12, None)), bins=30)
    axes[0].axvline(-1, color="r", ls="--", label="0.1 m")
    axes[0].set_xlabel("log10 final max |e| (m)")
    axes[0].legend()
    axes[1].hist(mm[np.isfinite(mm)], bins=30)
    axes[1].axvline(0, color="r", ls="--")
    axes[1].set_xlabel("min hard margin (m)")
    fig.suptitle(f"{len(rows)} scenarios")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
