"""Error-versus-time figures with +/- sigma envelopes (the paper's Figs. 4-6 and their
Monte Carlo forms), NEES/NIS plots, box plots and cost charts. PNG output via matplotlib (Agg).
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ARCMIN = np.pi / (180.0 * 60.0)

#: (title, unit, scale, component labels) of each error kind of TrackErrors.
ERROR_KINDS = {
    "att_rad": ("Attitude error", "arcmin", 1.0 / ARCMIN, ("phi_E", "phi_N", "phi_U")),
    "vel_m_s": ("Velocity error", "m/s", 1.0, ("v_E", "v_N")),
    "pos_m": ("Position error", "m", 1.0, ("East", "North")),
}


def _save(fig, path):
    """Save a figure as PNG and close it; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _finish(fig, ax, path, title, ylabel):
    """Label a one-panel figure, save it and close it; returns ``path``."""
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return _save(fig, path)


def plot_errors(series, kind, path, title=None):
    """Error components versus time, one panel per component, estimators overlaid.

    Parameters
    ----------
    series : dict
        label -> dict with ``t`` (K,) s, ``error`` (K, d) in SI (one run, or the RMS over
        runs), optional ``sigma`` (K, d) (the estimator's 1-sigma, drawn as a +/- envelope)
        and optional ``spread`` (K, d) (the 1-sigma of the error over Monte Carlo runs, drawn
        dashed).
    kind : str
        One of :data:`ERROR_KINDS`.
    path : path-like
        PNG file to write.
    """
    name, unit, scale, comps = ERROR_KINDS[kind]
    fig, axes = plt.subplots(len(comps), 1, figsize=(9, 2.4 * len(comps)), sharex=True, squeeze=False)
    for j, (ax, comp) in enumerate(zip(axes[:, 0], comps)):
        for i, (label, s) in enumerate(series.items()):
            color = f"C{i}"
            t_min = np.asarray(s["t"]) / 60.0
            ax.plot(t_min, np.asarray(s["error"])[:, j] * scale, color=color, lw=0.9, label=label)
            if s.get("sigma") is not None:
                sig = np.asarray(s["sigma"])[:, j] * scale
                ok = np.isfinite(sig)         # smoothers may give 1-sigma every N epochs only
                ax.fill_between(t_min[ok], -sig[ok], sig[ok], color=color, alpha=0.15, lw=0,
                                label=f"{label} ±1σ (estimated)")
            if s.get("spread") is not None:
                spr = np.asarray(s["spread"])[:, j] * scale
                ax.plot(t_min, spr, color=color, ls="--", lw=0.8, label=f"{label} 1σ over runs")
                ax.plot(t_min, -spr, color=color, ls="--", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{comp} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(title or name)
    axes[-1, 0].set_xlabel("time [min]")
    axes[0, 0].legend(fontsize=7, ncol=2, loc="upper right")
    return _save(fig, path)


def plot_consistency(series, band, path, title, ylabel):
    """Run-averaged NEES or NIS versus time with its chi-square band.

    ``series``: label -> (t (K,), value (K,)); ``band``: (lo, hi).
    """
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for i, (label, (t, value)) in enumerate(series.items()):
        ax.plot(np.asarray(t) / 60.0, value, color=f"C{i}", lw=0.8, label=label)
    ax.axhspan(band[0], band[1], color="0.5", alpha=0.2, label="95 % chi-square band")
    ax.set_yscale("log")
    ax.set_xlabel("time [min]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _finish(fig, ax, path, title, ylabel)


def plot_boxes(values, path, title, ylabel):
    """Box plot of per-run values: ``values`` is label -> 1-D array."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = list(values)
    ax.boxplot([np.asarray(values[k]) for k in labels], tick_labels=labels)
    ax.grid(alpha=0.3, axis="y")
    return _finish(fig, ax, path, title, ylabel)


def plot_bars(values, path, title, ylabel, log=False):
    """Bar chart (e.g. cost as a ratio to real time): ``values`` is label -> number."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    labels = list(values)
    ax.bar(labels, [values[k] for k in labels], color=[f"C{i}" for i in range(len(labels))])
    if log:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, axis="y")
    return _finish(fig, ax, path, title, ylabel)


def plot_innovations(series, path, title, unit, scale=1.0):
    """Innovations versus time with their predicted +/-2 sigma, one panel per component,
    estimators overlaid (for recorded data, where there is no truth).

    ``series``: label -> (t (J,) s, z (J, d), sigma (J, d)) in SI, sigma the square root of
    the diagonal of the innovation covariance; ``scale`` converts to ``unit``.
    """
    dims = max(np.asarray(z).shape[1] for _, z, _ in series.values())
    fig, axes = plt.subplots(dims, 1, figsize=(9, 2.6 * dims), sharex=True, squeeze=False)
    for i, (label, (t, z, sigma)) in enumerate(series.items()):
        t_min = np.asarray(t) / 60.0
        z, sigma = np.asarray(z) * scale, np.asarray(sigma) * scale
        for j in range(z.shape[1]):
            ax = axes[j, 0]
            ax.plot(t_min, z[:, j], ".", ms=2, color=f"C{i}", label=label)
            ax.plot(t_min, 2 * sigma[:, j], color=f"C{i}", lw=0.7, label=f"{label} ±2σ (predicted)")
            ax.plot(t_min, -2 * sigma[:, j], color=f"C{i}", lw=0.7)
    for j in range(dims):
        axes[j, 0].set_ylabel(f"component {j + 1} [{unit}]" if dims > 1 else f"innovation [{unit}]")
        axes[j, 0].grid(alpha=0.3)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("time [min]")
    axes[0, 0].legend(fontsize=7, ncol=2, loc="upper right")
    return _save(fig, path)
