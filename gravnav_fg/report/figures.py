"""Error-versus-time figures with +/- sigma envelopes (the paper's Figs. 4-6 and their
Monte Carlo forms), NEES/NIS plots, box plots and cost charts. PNG output via matplotlib (Agg).
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: (title, unit, scale, component labels) of each error kind of TrackErrors.
ERROR_KINDS = {
    "att_rad": ("Attitude error", "deg", np.rad2deg(1.0), ("East (φE)", "North (φN)", "Up (φU)")),
    "vel_m_s": ("Velocity error", "m/s", 1.0, ("East", "North")),
    "pos_m": ("Position error", "m", 1.0, ("East", "North")),
}

#: Legend placement of a one-panel figure: to the right of the axes, never over the data.
OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0, "fontsize": 8}


def _subplots(nrows=1, ncols=1, **kwargs):
    """``plt.subplots`` with constrained layout (which makes room for outside legends)."""
    return plt.subplots(nrows, ncols, layout="constrained", squeeze=False, **kwargs)


def _save(fig, path):
    """Save a figure as PNG and close it; returns ``path``."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _finish(fig, ax, path, title, ylabel):
    """Label a one-panel figure, save it and close it; returns ``path``."""
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return _save(fig, path)


def _time_unit(t_s):
    """(divisor, unit) for a time axis: minutes, or hours beyond three hours."""
    return (3600.0, "h") if np.nanmax(t_s, initial=0.0) > 3 * 3600.0 else (60.0, "min")


def _time_axis(ax, series, extra=()):
    """Set up a one-panel time plot of ``series`` ((t s, value) pairs): time label in minutes
    or hours, grid, and a logarithmic y axis where the values (and ``extra``) span more than
    two decades. Returns the divisor that turns seconds into the axis unit."""
    series = list(series)
    div, t_unit = _time_unit(np.concatenate([np.zeros(0)] + [np.asarray(t, float) for t, _ in series]))
    v = np.concatenate([np.asarray(extra, float)] + [np.asarray(value, float) for _, value in series])
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() > 100 * v.min():
        ax.set_yscale("log")
    ax.set_xlabel(f"time [{t_unit}]")
    ax.grid(alpha=0.3, which="both")
    return div


def plot_errors(series, kind, path, title=None):
    """Error components versus time as small multiples: one row per estimator, one column
    per component (axes shared within a column), so every panel shows one estimator only.

    Parameters
    ----------
    series : dict
        label -> dict with ``t`` (K,) s, ``error`` (K, d) in SI (one run, e.g. run 0),
        optional ``sigma`` (K, d) (the estimator's 1-sigma, drawn as a +/- band; NaN where
        not estimated) and optional ``spread`` (K, d) (the RMS of the error over Monte Carlo
        runs, drawn dashed as +/-).
    kind : str
        One of :data:`ERROR_KINDS`.
    path : path-like
        PNG file to write.
    title : str, optional
        Figure title (default: the kind's name).

    Returns
    -------
    path-like
        ``path``. The legend (line styles, shared by all panels) lies below the panels.
    """
    name, unit, scale, comps = ERROR_KINDS[kind]
    div, t_unit = _time_unit(np.concatenate([np.asarray(s["t"], float) for s in series.values()]))
    fig, axes = _subplots(len(series), len(comps), figsize=(3.4 * len(comps) + 1.0, 1.5 * len(series) + 1.4),
                          sharex=True, sharey="col")
    styles = {"error": dict(color="C0", lw=0.9), "sigma": dict(color="C1", alpha=0.3, lw=0),
              "spread": dict(color="k", ls="--", lw=0.8)}
    drawn = set()
    for row, (label, s) in zip(axes, series.items()):
        t = np.asarray(s["t"]) / div
        for j, ax in enumerate(row):
            if s.get("sigma") is not None:
                sig = np.asarray(s["sigma"])[:, j] * scale
                ok = np.isfinite(sig)         # smoothers may give 1-sigma every N epochs only
                ax.fill_between(t[ok], -sig[ok], sig[ok], **styles["sigma"])
                drawn.add("sigma")
            ax.plot(t, np.asarray(s["error"])[:, j] * scale, **styles["error"])
            if s.get("spread") is not None:
                spr = np.asarray(s["spread"])[:, j] * scale
                ax.plot(t, spr, **styles["spread"])
                ax.plot(t, -spr, **styles["spread"])
                drawn.add("spread")
            ax.axhline(0.0, color="0.4", lw=0.5)
            ax.grid(alpha=0.3)
        row[0].set_ylabel(f"{label}\nerror [{unit}]")
    for ax, comp in zip(axes[0], comps):
        ax.set_title(comp, fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel(f"time [{t_unit}]")
    handles = [plt.Line2D([], [], **styles["error"], label="first run's error")]
    if "sigma" in drawn:
        handles.append(plt.Rectangle((0, 0), 1, 1, **styles["sigma"], label="±1σ estimated (mean over runs)"))
    if "spread" in drawn:
        handles.append(plt.Line2D([], [], **styles["spread"], label="±RMS over runs"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=9, frameon=False)
    fig.suptitle(title or name)
    return _save(fig, path)


def plot_consistency(series, band, path, title, ylabel):
    """Run-averaged NEES or NIS versus time with its chi-square band.

    Parameters
    ----------
    series : dict
        label -> (t (K,) s, value (K,)).
    band : tuple of float
        (lo, hi) of the 95 % chi-square band of the run average.
    path : path-like
        PNG file to write.
    title, ylabel : str
        Axes title and y label.

    Returns
    -------
    path-like
        ``path``. The y axis is logarithmic where the values and band span more than two
        decades; the legend lies to the right of the axes.
    """
    fig, axes = _subplots(figsize=(9.5, 3.4))
    ax = axes[0, 0]
    ax.axhspan(band[0], band[1], color="0.5", alpha=0.25, lw=0, label="95 % chi-square band")
    div = _time_axis(ax, series.values(), extra=band)
    for i, (label, (t, value)) in enumerate(series.items()):
        ax.plot(np.asarray(t) / div, value, color=f"C{i}", lw=0.9, label=label)
    ax.legend(**OUTSIDE)
    return _finish(fig, ax, path, title, ylabel)


def plot_rms_with_bounds(curves, bounds, path, title, ylabel):
    """Estimators' RMS over runs versus time (solid) over lower bounds (dashed, grey shades).

    Parameters
    ----------
    curves, bounds : dict
        label -> (t (K,) s, value (K,)), e.g. the horizontal position RMS over runs and the
        filtering, fixed-lag and smoothing bounds' DRMS.
    path : path-like
        PNG file to write.
    title, ylabel : str

    Returns
    -------
    path-like
        ``path``; logarithmic y axis where the values span more than two decades.
    """
    fig, axes = _subplots(figsize=(9.5, 3.6))
    ax = axes[0, 0]
    div = _time_axis(ax, list(curves.values()) + list(bounds.values()))
    for i, (label, (t, value)) in enumerate(curves.items()):
        ax.plot(np.asarray(t) / div, value, color=f"C{i}", lw=0.9, label=label)
    for shade, (label, (t, value)) in zip(("0.0", "0.35", "0.6"), bounds.items()):
        ax.plot(np.asarray(t) / div, value, color=shade, lw=1.4, ls="--", label=f"bound: {label}")
    ax.legend(**OUTSIDE)
    return _finish(fig, ax, path, title, ylabel)


def plot_boxes(values, path, title, ylabel):
    """Box plot of per-run values: ``values`` is label -> 1-D array; returns ``path``."""
    fig, axes = _subplots(figsize=(7, 3.6))
    ax = axes[0, 0]
    labels = list(values)
    ax.boxplot([np.asarray(values[k]) for k in labels], tick_labels=labels)
    ax.tick_params(axis="x", labelrotation=20)
    ax.grid(alpha=0.3, axis="y")
    return _finish(fig, ax, path, title, ylabel)


def plot_bars(values, path, title, ylabel, log=False):
    """Bar chart (e.g. cost as a ratio to real time): ``values`` is label -> number;
    returns ``path``."""
    fig, axes = _subplots(figsize=(7, 3.6))
    ax = axes[0, 0]
    labels = list(values)
    ax.bar(labels, [values[k] for k in labels], color=[f"C{i}" for i in range(len(labels))])
    if log:
        ax.set_yscale("log")
    ax.tick_params(axis="x", labelrotation=20)
    ax.grid(alpha=0.3, axis="y")
    return _finish(fig, ax, path, title, ylabel)


def plot_innovations(series, path, title, unit, scale=1.0):
    """Innovations versus time with their predicted +/-2 sigma (for recorded data, where
    there is no truth) as small multiples: one row per estimator, one column per component.

    Parameters
    ----------
    series : dict
        label -> (t (J,) s, z (J, d), sigma (J, d)) in SI, sigma the square root of the
        diagonal of the innovation covariance.
    path : path-like
        PNG file to write.
    title, unit : str
        Figure title and the unit of the y axes.
    scale : float
        Converts SI to ``unit``.

    Returns
    -------
    path-like
        ``path``. The legend lies below the panels.
    """
    dims = max(np.asarray(z).shape[1] for _, z, _ in series.values())
    div, t_unit = _time_unit(np.concatenate([np.asarray(t, float) for t, _, _ in series.values()]))
    fig, axes = _subplots(len(series), dims, figsize=(4.5 * dims + 3.0, 1.5 * len(series) + 1.4),
                          sharex=True, sharey="col")
    styles = {"z": dict(ls="", marker=".", ms=2, color="C0"), "sigma": dict(color="C3", lw=0.8)}
    for row, (label, (t, z, sigma)) in zip(axes, series.items()):
        t = np.asarray(t) / div
        z, sigma = np.asarray(z) * scale, np.asarray(sigma) * scale
        for j, ax in enumerate(row):
            if j >= z.shape[1]:
                ax.set_axis_off()
                continue
            ax.plot(t, z[:, j], **styles["z"])
            ax.plot(t, 2 * sigma[:, j], **styles["sigma"])
            ax.plot(t, -2 * sigma[:, j], **styles["sigma"])
            ax.grid(alpha=0.3)
        row[0].set_ylabel(f"{label}\n[{unit}]")
    if dims > 1:
        for j, ax in enumerate(axes[0]):
            ax.set_title(f"component {j + 1}", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel(f"time [{t_unit}]")
    handles = [plt.Line2D([], [], **dict(styles["z"], ms=6), label="run 0 innovation"),
               plt.Line2D([], [], **styles["sigma"], label="±2σ predicted")]
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=9, frameon=False)
    fig.suptitle(title)
    return _save(fig, path)
