"""Matplotlib helpers shared by the figure modules, and the one-run overview that `simulate` writes.

mm, degrees and seconds at this edge; headless (Agg).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MM = 1e3


def save(fig, path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def snap_lines(ax, res) -> None:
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
        snap_lines(a, res)
        a.grid(alpha=0.3)
    ax[0].set_title(title or "closed-loop run (dotted red: snaps)")
    return save(fig, path)


def sigma_and_error(ax_sigma, ax_error, runs, log_error: bool) -> None:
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
