"""The paper's Section VI figures as PNG; the only module that imports matplotlib (cli, lazily)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from swarm.core import law  # noqa: E402
from swarm.core.geometry import closest_pairs  # noqa: E402
from swarm.sim.result import SimResult  # noqa: E402

PAPER_SNAPSHOTS_S = (0.0, 1.0, 16.0, 30.0, 50.0)  # Fig. 2 of the paper (its 50 s run)


def snapshot_times(t_end: float) -> tuple[float, ...]:
    """The formation snapshots: the paper's for its 50 s run, else 0, 1 s, a third, two
    thirds and the end (a run always shows its final formation)."""
    if abs(t_end - 50.0) < 1e-6:
        return PAPER_SNAPSHOTS_S
    if t_end <= 3.0:
        return (0.0, t_end)
    return (0.0, 1.0, round(t_end / 3.0, 1), round(2.0 * t_end / 3.0, 1), t_end)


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
    fig, (ax, ins) = plt.subplots(1, 2, figsize=(12, 6), width_ratios=(3, 1))
    colors = plt.cm.tab10(np.arange(n))
    ax.plot(tr.p0[:, 0], tr.p0[:, 1], "k-", lw=1.5, label="target")
    for i in range(n):
        ax.plot(tr.p[:, i, 0], tr.p[:, i, 1], ":", color=colors[i], lw=1.2, label=f"agent {i + 1}")
    snaps = [s for s in snapshot_times(float(tr.t[-1])) if s <= tr.t[-1] + 1e-9]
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
    ax.legend(loc="best", fontsize=8, ncol=2)
    # the first second, zoomed (the paper's inset), beside the plot so it hides no data
    k1 = _idx(tr.t, 1.0)
    for i in range(n):
        ins.plot(tr.p[: k1 + 1, i, 0], tr.p[: k1 + 1, i, 1], "-", color=colors[i], lw=1)
    ins.plot(tr.p0[: k1 + 1, 0], tr.p0[: k1 + 1, 1], "k-", lw=1)
    _formation_lines(ins, tr.p[k1], tr.p0[k1], dict(color="tab:red", lw=0.6))
    ins.set_aspect("equal", adjustable="datalim")
    ins.set_title("the first second (zoom)", fontsize=9)
    ins.grid(True, alpha=0.3)
    ins.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def heading_errors(res: SimResult, path: Path) -> None:
    """The law's e_theta against its bound and T_max (exact, deployed); in SITL the heading
    against the target's direction of travel (ground truth has no theta_id), without them."""
    tr = res.traj
    ctl = res.model.scenario.control
    bound = math.degrees(ctl.heading_error_bound_rad)
    t_max = law.fixed_time_bound(*ctl.heading_gains)
    sitl = res.mode == "sitl"
    fig, (ax, ins) = plt.subplots(1, 2, figsize=(12, 4.5), width_ratios=(2, 1))
    e = np.degrees(tr.e_theta)
    for i in range(res.model.n):
        lab = f"agent {i + 1}" if sitl else f"$e_{{\\theta_{i + 1}}}$"
        ax.plot(tr.t, e[:, i], lw=1.2, label=lab)
        ins.plot(tr.t, e[:, i], lw=1)
    if not sitl:
        for a in (ax, ins):
            for sgn in (1, -1):
                a.axhline(sgn * bound, color="red", ls="--", lw=1,
                          label=f"bound $\\pm${bound:g} deg" if sgn > 0 and a is ax else None)
            a.axvline(t_max, color="grey", ls=":", lw=1.2,
                      label=f"$T_{{max}}$ = {t_max:.2f} s" if a is ax else None)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("heading against the target's direction (deg)" if sitl else
                  "heading error $e_\\theta$ (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    ax.set_title("heading against the target's direction of travel (ground truth)" if sitl
                 else "heading errors $e_\\theta$, the bound $\\bar e_\\theta$ and "
                      "the fixed-time bound $T_{max}$")
    t_zoom = min(max(5.0, 1.5 * t_max), float(tr.t[-1]))
    ins.set_xlim(0.0, t_zoom)
    ins.set_title(f"0-{t_zoom:.1f} s (zoom)", fontsize=9)
    ins.set_xlabel("t (s)", fontsize=8)
    ins.grid(True, alpha=0.3)
    ins.tick_params(labelsize=7)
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
        data = np.r_[vel[:, :, k].ravel(), tr.v0[:, k]]
        lo, hi = np.percentile(data, [2, 98])
        pad = 0.5 + 0.2 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        _annotate_off_scale(ax, tr.t, vel[:, :, k], lo - pad, hi + pad, "m/s")
        ax.set_ylabel(f"velocity {lab} (m/s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("agents' velocities against the target's $v_0$ (axes clipped to the "
                      "2-98 % range)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _annotate_off_scale(ax, t: np.ndarray, y: np.ndarray, lo: float, hi: float,
                        unit: str) -> None:
    """Say where the data leaves a clipped axis: the most extreme value and its time."""
    k_hi, k_lo = np.unravel_index(np.argmax(y), y.shape), np.unravel_index(np.argmin(y), y.shape)
    notes = []
    if y[k_hi] > hi:
        notes.append(f"off scale: peak {y[k_hi]:.3g} {unit} (agent {k_hi[1] + 1}, "
                     f"t = {t[k_hi[0]]:.2f} s)")
    if y[k_lo] < lo:
        notes.append(f"off scale: low {y[k_lo]:.3g} {unit} (agent {k_lo[1] + 1}, "
                     f"t = {t[k_lo[0]]:.2f} s)")
    if notes:
        ax.text(0.01, 0.02, "\n".join(notes), transform=ax.transAxes, fontsize=7,
                va="bottom", color="darkred",
                bbox=dict(boxstyle="round", fc="white", ec="darkred", alpha=0.85))


def distances(res: SimResult, path: Path) -> None:
    """Every edge's distance against its hard limits d_min / d_max, and the smallest distance
    between any two vehicles (edges or not) against the smallest d_min: the first check."""
    tr = res.traj
    m = res.model
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 8), sharex=True)
    colors = plt.cm.tab10(np.arange(len(m.names)) % 10)
    for k, name in enumerate(m.names):
        ax.plot(tr.t, tr.d[:, k], lw=1, color=colors[k], label=name)
    lims = sorted({(float(a), float(b)) for a, b in zip(m.d_min, m.d_max)})
    for k, (lo, hi) in enumerate(lims):
        ax.axhline(lo, color="red", ls="--", lw=0.9, label="$d_{min}$" if k == 0 else None)
        ax.axhline(hi, color="purple", ls="--", lw=0.9, label="$d_{max}$" if k == 0 else None)
    ax.set_ylabel("edge distance (m)")
    ax.set_title("edge distances and their hard limits")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=5, loc="best")
    closest, ci, cj = closest_pairs(tr.p)
    ax2.plot(tr.t, closest, "k-", lw=1.2, label="closest pair of vehicles")
    d_min = m.collision_distance_m
    ax2.axhline(d_min, color="red", ls="--", lw=1,
                label=f"collision distance (smallest vehicle $d_{{min}}$) = {d_min:g} m")
    k = int(np.argmin(closest))
    pair = f"{ci[k] + 1}-{cj[k] + 1}"
    ax2.annotate(f"{closest[k]:.2f} m ({pair}) at {tr.t[k]:.2f} s", (tr.t[k], closest[k]),
                 textcoords="offset points", xytext=(10, 10), fontsize=8,
                 arrowprops=dict(arrowstyle="->", lw=0.8))
    ax2.set_ylim(0.0, max(3.0 * d_min, float(np.percentile(closest, 95)) * 1.2))
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("distance (m)")
    ax2.set_title("the smallest distance between any two vehicles")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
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
    fig.suptitle("formation errors and their prescribed-performance bounds (m)" if
                 res.mode == "exact" else
                 "formation errors and the nominal funnel (m): the agents' funnel clocks wait "
                 "while a command is limited\n(funnel_relaxed_s in summary.json), so their own "
                 "bounds are wider than these; the hard limits are in distances.png")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(res: SimResult, out_dir: str | Path) -> list[Path]:
    """Write positions.png, heading_errors.png, velocities.png, formation_errors.png and
    distances.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fn in (("positions", positions), ("heading_errors", heading_errors),
                     ("velocities", velocities), ("formation_errors", formation_errors),
                     ("distances", distances)):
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
