"""The pictures of an exploration run (matplotlib, Agg): the map as a figure (shaded heights with a
colour bar beside the DESIGN.md classes, metric axes, scale bar, paths, start and end), the
estimated against the true trajectory with the position error over time (as evo draws them), the
map's errors against the truth (the cells behind map_rmse_m and misclassified_fraction), and
coverage and explored area over simulated time.
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: files only, no display needed

import matplotlib.patheffects as pe  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import pyplot as plt  # noqa: E402
from matplotlib.colors import LightSource, ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402

from hexdrake.atomic import atomic_path  # noqa: E402
from hexdrake.evaluation.exploration import ErrorCells  # noqa: E402
from hexdrake.mapping.image import CLASS_COLOURS, TRAVELLED_COLOUR, WAYPOINT_COLOUR  # noqa: E402
from hexdrake.mapping.layers import CellClass, DenseLayers  # noqa: E402

DPI = 110
TRUE_COLOUR = tuple(c / 255 for c in TRAVELLED_COLOUR)  # the travelled path: dark blue
EST_COLOUR = (0.85, 0.1, 0.75)  # the estimate: magenta, apart from every class colour
CLASS_NAMES = ("unknown", "traversable", "untraversable", "grown untraversable", "frontier")
WALL_GREY = (0.33, 0.33, 0.38)  # heights above the colour range (walls, rocks)
LOW_BLUE = (0.1, 0.25, 0.55)  # heights below it (pits)
HALO = [pe.Stroke(linewidth=3.2, foreground="white"), pe.Normal()]


def save_figure(fig, path) -> Path:
    """Writes a figure as PNG atomically (hexdrake.atomic) and closes it."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI)
    finally:
        plt.close(fig)
    return path


def _extent(layers: DenseLayers) -> list[float]:
    """imshow extent (left, right, bottom, top) of [i, j] arrays drawn transposed (x right, y up)."""
    x0, y0 = layers.origin
    ni, nj = layers.shape
    r = layers.resolution
    return [x0, x0 + ni * r, y0, y0 + nj * r]


def _panel_height(width: float, aspect: float) -> float:
    """Figure height for two map panels side by side: the panels' height plus titles, labels and
    the legend below (inches)."""
    return float(np.clip((width / 2 - 1.3) * aspect + 2.3, 4.0, 11.0))


def _nice_length(span_m: float) -> float:
    """A round scale-bar length near a fifth of the span: 0.1, 0.2, 0.5, 1, 2, 5, ... m."""
    target = max(span_m / 5, 1e-3)
    base = 10 ** np.floor(np.log10(target))
    return float(max(m * base for m in (1, 2, 5) if m * base <= target))


def _scale_bar(ax, span_m: float) -> None:
    n = _nice_length(span_m)
    label = f"{n:g} m" if n >= 1 else f"{n * 100:g} cm"
    bar = AnchoredSizeBar(
        ax.transData, n, label, "lower right", pad=0.4, borderpad=0.6, sep=4, frameon=True,
        size_vertical=span_m / 150,
    )  # fmt: skip
    bar.patch.set_alpha(0.8)
    ax.add_artist(bar)


def _paths(ax, true_xy, est_xy, waypoints=None) -> list:
    """Draws the true and estimated paths, start, end and waypoints; returns legend handles."""
    handles = []
    if waypoints is not None and len(waypoints):
        w = np.asarray(waypoints)[:, :2]
        handles += ax.plot(
            w[:, 0], w[:, 1], "o", ms=5, color=tuple(c / 255 for c in WAYPOINT_COLOUR),
            mec="k", mew=0.6, ls="none", label="frontier waypoints",
        )  # fmt: skip
    if true_xy is not None and len(true_xy):
        (line,) = ax.plot(*true_xy[:, :2].T, "-", lw=1.8, color=TRUE_COLOUR, label="true path")
        line.set_path_effects(HALO)
        handles.append(line)
    if est_xy is not None and len(est_xy):  # over the true path: visible where they agree
        handles += ax.plot(
            *est_xy[:, :2].T, ls=(0, (3, 2)), lw=1.3, color=EST_COLOUR, label="estimated path"
        )
    if true_xy is not None and len(true_xy):
        handles += ax.plot(
            *true_xy[0, :2], "o", ms=9, mfc="white", mec="k", mew=2, ls="none", label="start"
        )
        handles += ax.plot(
            *true_xy[-1, :2], "X", ms=10, mfc="yellow", mec="k", mew=1.2, ls="none", label="end"
        )
    return handles


def map_figure(
    layers: DenseLayers,
    *,
    true_xy=None,
    est_xy=None,
    waypoints=None,
    title: str = "",
):
    """Two panels over the same metric axes: the heights hill-shaded with a colour bar
    (grid_map-style) and the cell classes of DESIGN.md over the shading, with a legend."""
    ext = _extent(layers)
    span = max(ext[1] - ext[0], ext[3] - ext[2], layers.resolution)
    aspect = (ext[3] - ext[2]) / max(ext[1] - ext[0], 1e-9)
    width = 13.0
    height = _panel_height(width, aspect)
    fig, axes = plt.subplots(1, 2, figsize=(width, height), layout="constrained", sharey=True)
    z = np.asarray(layers.elevation, dtype=float).T  # (J, I): rows are y
    known = np.isfinite(z)
    cmap = plt.get_cmap("terrain")
    cmap = ListedColormap(cmap(np.linspace(0.22, 0.82, 256))).with_extremes(  # green to brown
        over=WALL_GREY, under=LOW_BLUE
    )
    ground = known & (np.asarray(layers.cell_class).T == CellClass.TRAVERSABLE)
    if known.any():
        # The colour range spans the walkable ground, so its relief reads; walls saturate (and,
        # with no traversable cell, the 1-99 % of the known heights).
        if ground.any():
            lo, hi = float(z[ground].min()), float(z[ground].max())
        else:
            lo, hi = np.percentile(z[known], [1, 99])
        hi = hi if hi > lo else lo + 1e-3
        zf = np.where(known, z, lo)
        shade = LightSource(azdeg=315, altdeg=45).hillshade(
            zf, vert_exag=1.0, dx=layers.resolution, dy=layers.resolution
        )
    else:
        lo, hi, shade = 0.0, 1.0, np.ones_like(z)
    # Heights: colour by height, darkened by the hillshade so steps and cracks read.
    rgb = cmap(plt.Normalize(lo, hi)(np.where(known, z, lo)))[..., :3]  # over/under colours
    rgb = rgb * (0.55 + 0.45 * shade[..., None])
    rgba = np.dstack([rgb, known.astype(float)])
    ax = axes[0]
    ax.imshow(rgba, origin="lower", extent=ext, interpolation="nearest")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(lo, hi))
    cb = fig.colorbar(sm, ax=ax, shrink=0.8, pad=0.02, extend="both")
    cb.set_label("height [m] (grey: above the traversable cells' range)")
    ax.set_title("elevation (hill-shaded; white: unknown)")
    # Classes over a light copy of the shading.
    cls = np.minimum(np.asarray(layers.cell_class).T, len(CLASS_COLOURS) - 1)
    col = CLASS_COLOURS[cls] / 255.0
    classed = known & (cls != CellClass.UNKNOWN)  # unknown stays white even with a height
    shaded = np.where(classed[..., None], col * (0.75 + 0.25 * shade[..., None]), col)
    axes[1].imshow(shaded, origin="lower", extent=ext, interpolation="nearest")
    axes[1].set_title("cell classes (eq. 24, grown, frontier)")
    handles = []
    for k, ax in enumerate(axes):
        h = _paths(ax, true_xy, est_xy, waypoints if k == 1 else None)
        handles = h if k == 1 else handles
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        _scale_bar(ax, span)
    axes[0].set_ylabel("y [m]")
    present = set(np.unique(cls).tolist())
    patches = [
        Patch(facecolor=CLASS_COLOURS[c] / 255.0, edgecolor="0.4", label=CLASS_NAMES[c])
        for c in CellClass
        if c in present
    ]
    fig.legend(
        handles=patches + handles, loc="outside lower center", ncol=min(5, len(patches + handles)),
        frameon=False,
    )  # fmt: skip
    fig.get_layout_engine().set(wspace=0.06)
    if title:
        fig.suptitle(title, fontsize=13)
    return fig


def position_errors(true_t, true_p, est_t, est_p) -> tuple[np.ndarray, np.ndarray]:
    """(times, |p_est - p_true| in m) at the estimate's times inside the true trajectory's span,
    the true position linearly interpolated there (no alignment: both start at the true start)."""
    true_t, est_t = np.asarray(true_t, float), np.asarray(est_t, float)
    if len(true_t) < 2 or len(est_t) == 0:
        return np.zeros(0), np.zeros(0)
    keep = (est_t >= true_t[0]) & (est_t <= true_t[-1])
    t = est_t[keep]
    ref = np.column_stack([np.interp(t, true_t, true_p[:, k]) for k in range(3)])
    return t, np.linalg.norm(np.asarray(est_p, float)[keep, :3] - ref, axis=1)


def trajectory_figure(true_traj, est_traj, *, title: str = ""):
    """evo's two plots side by side: the paths in x-y (reference dashed grey, estimate in colour,
    equal axes) and the position error over time with its RMSE, median, mean and +-1 std band."""
    (tt, tp, _), (et, ep, _) = true_traj, est_traj
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, 5.2), layout="constrained")
    if len(tp):
        a0.plot(tp[:, 0], tp[:, 1], "--", color="0.45", lw=1.5, label="true (reference)")
        a0.plot(*tp[0, :2], "o", ms=8, mfc="white", mec="k", mew=2, ls="none", label="start")
    if len(ep):
        a0.plot(ep[:, 0], ep[:, 1], "-", color=EST_COLOUR, lw=1.3, label="estimated")
    a0.set_aspect("equal", adjustable="datalim")
    a0.set_xlabel("x [m]")
    a0.set_ylabel("y [m]")
    a0.grid(True, alpha=0.3)
    if len(tp) or len(ep):
        a0.legend(loc="best")
    a0.set_title("path (x-y, equal scales)")
    t, e = position_errors(tt, tp, et, ep)
    e_cm = 100 * e
    a1.plot(t, e_cm, color=EST_COLOUR, lw=1.2, label="position error")
    if len(e_cm):
        rmse, mean, med, std = (
            np.sqrt(np.mean(e_cm**2)), e_cm.mean(), np.median(e_cm), e_cm.std()
        )  # fmt: skip
        a1.axhline(rmse, color="tab:blue", lw=1.2, label=f"rmse {rmse:.2f} cm")
        a1.axhline(med, color="tab:orange", lw=1.2, label=f"median {med:.2f} cm")
        a1.axhline(mean, color="tab:green", lw=1.2, label=f"mean {mean:.2f} cm")
        a1.axhspan(mean - std, mean + std, color="0.6", alpha=0.25, label=f"std {std:.2f} cm")
        a1.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    a1.set_ylim(bottom=0)
    a1.set_xlabel("simulated time [s]")
    a1.set_ylabel("|p_est - p_true| [cm]")
    a1.grid(True, alpha=0.3)
    a1.legend(loc="upper left")
    a1.set_title("position error over time (no alignment)")
    if title:
        fig.suptitle(title, fontsize=13)
    return fig


def errors_figure(layers: DenseLayers, cells: ErrorCells, *, title: str = ""):
    """Where the map differs from the truth: the height error on the cells map_rmse_m counts, and
    the known cells whose UNTRAVERSABLE flag disagrees with the truth (misclassified_fraction)."""
    ext = _extent(layers)
    span = max(ext[1] - ext[0], ext[3] - ext[2], layers.resolution)
    aspect = (ext[3] - ext[2]) / max(ext[1] - ext[0], 1e-9)
    height = _panel_height(13.0, aspect)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(13, height), layout="constrained", sharey=True)
    known = (np.asarray(layers.cell_class) != CellClass.UNKNOWN).T
    backdrop = np.ones(known.shape + (3,))
    backdrop[known] = 0.85  # known cells not counted: light grey; unknown: white
    err_cm = 100 * cells.height_error.T
    counted = np.isfinite(err_cm)
    lim = float(np.percentile(np.abs(err_cm[counted]), 99)) if counted.any() else 1.0
    lim = max(lim, 0.5)
    a0.imshow(backdrop, origin="lower", extent=ext, interpolation="nearest")
    im = a0.imshow(
        np.ma.masked_invalid(err_cm), origin="lower", extent=ext, interpolation="nearest",
        cmap="RdBu_r", vmin=-lim, vmax=lim,
    )  # fmt: skip
    cb = fig.colorbar(im, ax=a0, shrink=0.85, pad=0.01, extend="both")
    cb.set_label("map - true height [cm]")
    n = int(counted.sum())
    rmse = float(np.sqrt(np.mean(err_cm[counted] ** 2))) if n else float("nan")
    a0.set_title(f"height error, walkable ground: RMSE {rmse:.2f} cm ({n} cells)")
    mis = np.ones(known.shape + (3,))
    mis[known] = 0.85
    fu, mu = cells.false_untraversable.T, cells.missed_untraversable.T
    FU, MU = (0.9, 0.45, 0.0), (0.45, 0.0, 0.6)
    mis[fu], mis[mu] = FU, MU
    a1.imshow(mis, origin="lower", extent=ext, interpolation="nearest")
    n_cmp = int(cells.compared.sum())
    frac = (fu.sum() + mu.sum()) / n_cmp if n_cmp else float("nan")
    a1.set_title(f"misclassified: {frac:.3f} of the {n_cmp} known cells")
    fig.legend(
        handles=[
            Patch(facecolor=FU, label=f"map untraversable, truly traversable ({int(fu.sum())})"),
            Patch(facecolor=MU, label=f"map traversable, truly untraversable ({int(mu.sum())})"),
            Patch(facecolor=(0.85,) * 3, edgecolor="0.5", label="known, agrees / not counted"),
            Patch(facecolor="white", edgecolor="0.5", label="unknown"),
        ],
        loc="outside lower center",
        ncol=2,
        frameon=False,
    )
    for ax in (a0, a1):
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        _scale_bar(ax, span)
    a0.set_ylabel("y [m]")
    if title:
        fig.suptitle(title, fontsize=13)
    return fig


def coverage_figure(samples: list[dict], *, title: str = ""):
    """Coverage (of the truly reachable area) and explored area over simulated time."""
    t = np.array([s["sim_time_s"] for s in samples], dtype=float)
    cov = np.array([s["coverage"] for s in samples], dtype=float)
    area = np.array([s["explored_area_m2"] for s in samples], dtype=float)
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 6.5), layout="constrained", sharex=True)
    a0.plot(t, 100 * cov, "-", color="tab:green", lw=2)
    a0.set_ylim(0, 102)
    a0.set_ylabel("coverage [%]")
    a0.grid(True, alpha=0.3)
    a0.set_title("coverage: known cells among the truly reachable ones")
    a1.plot(t, area, "-", color="tab:blue", lw=2)
    a1.set_ylim(bottom=0)
    a1.set_ylabel("explored area [m²]")
    a1.set_xlabel("simulated time [s]")
    a1.grid(True, alpha=0.3)
    a1.set_title("explored area: every known cell")
    if len(t):
        a1.set_xlim(0, max(t[-1], 1e-3))
    if title:
        fig.suptitle(title, fontsize=13)
    return fig
