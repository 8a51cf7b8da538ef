"""Figures of a demo run (the ``plots`` extra: matplotlib)."""
from __future__ import annotations

from pathlib import Path

from flightcore.dataset import read
from flightcore.extras import require


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def require_pyplot():
    """matplotlib.pyplot on the Agg backend, or :class:`flightcore.extras.MissingExtraError`
    (an ImportError) naming the ``plots`` extra."""
    require("matplotlib").use("Agg")
    return require("matplotlib.pyplot")


def plot_demo(result: dict, path: str | Path) -> Path:
    """Altitude tracking and residual of both demo flights, one PNG."""
    plt = require_pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for label, key, color in (("no feedforward", "no_ff", "tab:red"), (f"feedforward ({result['predictor']})", "ff", "tab:blue")):
        d = read(result[key]["dataset"])
        m = d["tracking"] == 1
        t = d["t_traj_s"][m]
        if key == "no_ff":
            axes[0].plot(t, d["z_ref_up_m"][m], color="black", lw=1, label="reference")
            axes[2].plot(t, d["residual_N"][m], color="gray", lw=0.6, label="residual (telemetry)")
        axes[0].plot(t, d["z_up_m"][m], color=color, lw=1, label=label)
        axes[1].plot(t, 100 * (d["z_up_m"][m] - d["z_ref_up_m"][m]), color=color, lw=1,
                     label=f"{label}: RMSE {100 * result[key]['rmse_m']:.2f} cm")
        if key == "ff":
            axes[2].plot(t, d["prediction_N"][m], color=color, lw=0.8, label="prediction")
    axes[0].set_ylabel("altitude above home (m)")
    axes[1].set_ylabel("tracking error (cm)")
    axes[2].set_ylabel("residual force (N)")
    axes[2].set_xlabel("trajectory time (s)")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result['scene']} scene, {result['trajectory']}: altitude RMSE "
                 f"{100 * result['rmse_no_ff_m']:.2f} -> {100 * result['rmse_ff_m']:.2f} cm")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
