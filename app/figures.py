"""Matplotlib figures of closed-loop runs (mm, degrees and seconds at this edge).  Headless (Agg)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ctr_core.maps import wrap  # noqa: E402

MM = 1e3


def _save(fig, path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _snap_lines(ax, res) -> None:
    for e in res.snaps:
        ax.axvline(e.time, color="crimson", lw=0.8, ls=":")


def run_overview(res, path, title: str = "") -> str:
    """S, errors, σ_C and joints of one run (the `simulate` plot)."""
    L = res.log
    t = L["time"]
    n = L["alpha"].shape[1]
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, L["stability"], label="model S")
    ax[0].plot(t, L["stability_physical"], "--", label="physical S")
    ax[0].axhline(res.config["gains"]["threshold"], color="grey", lw=0.8, label="S*")
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("S")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].semilogy(t, np.maximum(L["error_model"] * MM, 1e-6), label="model")
    ax[1].semilogy(t, np.maximum(L["error_physical"] * MM, 1e-6), "--", label="physical")
    ax[1].set_ylabel("tip error [mm]")
    ax[1].legend(loc="upper right", fontsize=8)
    ax[2].plot(t, L["sigma_c"] * MM)
    ax[2].set_ylabel("σ_C [mm/N]")
    for i in range(n):
        ax[3].plot(t, L["q_model"][:, n + i] * MM, label=f"r{i + 1}")
    ax[3].set_ylabel("r [mm]")
    ax[3].set_xlabel("time [s]")
    ax[3].legend(loc="upper right", fontsize=8)
    for a in ax:
        _snap_lines(a, res)
        a.grid(alpha=0.3)
    ax[0].set_title(title or "closed-loop run (dotted red: snaps)")
    return _save(fig, path)


def fig4(unaware, aware, path) -> str:
    """Paper Fig. 4: S and tracking error, (a) stability-unaware, (b) stability-aware."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for col, (res, name) in enumerate(((unaware, "(a) stability-unaware"), (aware, "(b) stability-aware"))):
        L = res.log
        t = L["time"]
        ax[0, col].plot(t, L["stability"], label="model S")
        ax[0, col].axhline(0, color="k", lw=0.6)
        ax[0, col].set_title(f"{name}: {len(res.snaps)} snap(s)")
        ax[0, col].set_ylabel("S")
        ax[1, col].plot(t, L["error_model"] * MM, label="model error")
        ax[1, col].plot(t, L["error_physical"] * MM, "--", label="physical error")
        ax[1, col].set_ylabel("tip error [mm]")
        ax[1, col].set_xlabel("time [s]")
        ax[1, col].legend(fontsize=8)
        for a in ax[:, col]:
            _snap_lines(a, res)
            a.grid(alpha=0.3)
    return _save(fig, path)


def fig5(maps, unaware, path) -> str:
    """Paper Fig. 5: S over relative tip angles at each snap's r, with the model trail and before/after points."""
    k = max(len(maps), 1)
    fig, axes = plt.subplots(1, k, figsize=(5.2 * k, 4.6), squeeze=False)
    L = unaware.log
    n = L["alpha"].shape[1]
    for ax, (m, ev) in zip(axes[0], maps):
        ext = np.degrees([m.theta3[0], m.theta3[-1], m.theta2[0], m.theta2[-1]])
        im = ax.imshow(np.clip(m.stability, 0, 1), origin="lower", extent=ext, aspect="auto", cmap="viridis")
        ax.contour(np.degrees(m.theta3), np.degrees(m.theta2), m.stability, levels=[0.0], colors="red",
                   linewidths=1.2)
        sel = (L["time"] > ev.time - 0.3) & (L["time"] < ev.time)
        th = np.degrees(wrap(L["q_physical"][sel, 1:n] - L["q_physical"][sel, :1]))
        ax.plot(th[:, 1], th[:, 0], ".", ms=1.5, color="white", label="robot trail (0.3 s)")
        b, a = (np.degrees(x) for x in ev.relative_angles())
        ax.plot(b[1], b[0], "o", color="orange", mec="k", label="before snap")
        ax.plot(a[1], a[0], "o", color="magenta", mec="k", label="after snap")
        ax.set_xlabel("θ3 [deg]")
        ax.set_ylabel("θ2 [deg]")
        ax.set_title(f"snap at t = {ev.time:.3f} s, r = {np.round(m.r * MM, 1).tolist()} mm", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        fig.colorbar(im, ax=ax, label="S (truncated to [0, 1])")
    return _save(fig, path)


def fig6(aware, path) -> str:
    """Paper Fig. 6: φ_s for the rotational and translational joints, with S."""
    L = aware.log
    t = L["time"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for a, key, name in ((ax[0], "phi_rotation", "φ_s,ψL"), (ax[1], "phi_translation", "φ_s,r")):
        a.plot(t, L[key], color="tab:purple", label=name)
        a.set_ylabel(name)
        a.set_ylim(-0.02, 1.02)
        b = a.twinx()
        b.plot(t, L["stability"], color="tab:green", lw=0.8, label="S")
        b.set_ylim(0.0, 1.5)
        b.set_ylabel("S (green, axis cut at 1.5)")
        a.grid(alpha=0.3)
    ax[1].set_xlabel("time [s]")
    return _save(fig, path)


def fig7(runs, path) -> str:
    """Paper Fig. 7: S and tracking error over the first 0.3 s … whole run for each threshold S*."""
    fig, ax = plt.subplots(3, 1, figsize=(8, 9))
    for thr, res in runs.items():
        L = res.log
        ax[0].plot(L["time"], L["stability"], label=f"S* = {thr:g}")
        ax[1].plot(L["time"], L["error_model"] * MM, label=f"S* = {thr:g}")
        sel = L["time"] <= 0.3
        ax[2].plot(L["time"][sel], L["error_model"][sel] * MM, label=f"S* = {thr:g}")
    ax[0].set_ylabel("S")
    ax[1].set_ylabel("tip error [mm]")
    ax[2].set_ylabel("tip error [mm]")
    ax[2].set_title("first 0.3 s", fontsize=9)
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    return _save(fig, path)


def _sigma_and_error(ax_sigma, ax_error, runs, log_error: bool) -> None:
    """σ_C and the model tip error of several named runs, one line each, labelled."""
    for name, res in runs.items():
        ax_sigma.plot(res.log["time"], res.log["sigma_c"] * MM, label=name)
        if log_error:
            ax_error.semilogy(res.log["time"], np.maximum(res.log["error_model"] * MM, 1e-6), label=name)
        else:
            ax_error.plot(res.log["time"], res.log["error_model"] * MM, label=name)
    ax_sigma.set_ylabel("σ_C [mm/N]")
    ax_error.set_ylabel("tip error [mm]")
    ax_error.set_xlabel("time [s]")
    for a in (ax_sigma, ax_error):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)


def fig8(runs, path) -> str:
    """Paper Fig. 8: σ_C along the torus for α_C = 0, +300, −300; the max/min ratio; tracking error."""
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    _sigma_and_error(ax[0], ax[2], runs, log_error=False)
    ratio = runs["maximise"].log["sigma_c"] / runs["minimise"].log["sigma_c"]
    ax[1].plot(runs["maximise"].log["time"], ratio, color="k")
    ax[1].set_ylabel("σ_C max / σ_C min")
    ax[1].grid(alpha=0.3)
    return _save(fig, path)


def fig9(res, path) -> str:
    """Paper Fig. 9: regulation with α_C switching sign: α_C, tip angles, exposed lengths, σ_C (and the error)."""
    L = res.log
    t = L["time"]
    n = L["alpha"].shape[1]
    fig, ax = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    ax[0].plot(t, L["alpha_c"])
    ax[0].set_ylabel("α_C")
    for i in range(n):
        ax[1].plot(t, np.degrees(L["q_model"][:, i]), label=f"ψ{i + 1}L")
        ax[2].plot(t, L["q_model"][:, n + i] * MM, label=f"r{i + 1}")
    ax[1].set_ylabel("tip angle [deg]")
    ax[2].set_ylabel("r [mm]")
    ax[1].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    ax[3].plot(t, L["sigma_c"] * MM)
    ax[3].set_ylabel("σ_C [mm/N]")
    ax[4].semilogy(t, np.maximum(L["error_model"] * MM, 1e-6))
    ax[4].set_ylabel("tip error [mm]")
    ax[4].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    return _save(fig, path)


def sec42(runs, path) -> str:
    """§4.2 (simulated): σ_C while regulating at [50, 0, 100] mm on the Table 4 robot."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    _sigma_and_error(ax[0], ax[1], runs, log_error=True)
    return _save(fig, path)
