"""Pictures of the bottom-up stage (matplotlib, Agg backend): what a user looks at to see
whether a frame was segmented well.

* :func:`plot_embedding` -- the voxels in the 6-D Laplacian eigenspace, seen in two 3-D
  projections, with the fitted splines drawn over them and colour-coded by chain (the
  paper's Figure 4 (d-f), "splines colour coded according to index");
* :func:`plot_chains` -- the voxels in 3-D coloured by chain, with the skeleton curves and
  joints (the paper's Figure 6), from the front and from the side;
* :func:`plot_frame` -- both in one picture, titled with the verdict (registered, or the
  reason for the rejection).

The 3-D projections of the eigenspace use its principal directions (of the voxel cloud in
eigenspace), so the picture does not depend on the arbitrary signs or mixing of
near-degenerate eigenvectors either.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .chains import CHAINS

__all__ = ["CHAIN_COLOURS", "plot_embedding", "plot_chains", "plot_frame"]

CHAIN_COLOURS = {
    "trunk": "#7f7f7f", "head": "#9467bd", "r_arm": "#d62728", "l_arm": "#ff7f0e",
    "r_leg": "#1f77b4", "l_leg": "#17becf",
}
"""Colour of each chain (right side in the warm / dark tones, left in the light ones)."""

_INDEX_COLOURS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4"]
_UNSEEN = "#d0d0d0"


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _node_colours(result):
    """(colours per graph node, legend entries, per-chain spline colour list)."""
    emap = result.eigenmap
    n = emap.graph.n
    search = result.search
    if result.ok:
        lab = result.registration.labels
        cols = np.array([CHAIN_COLOURS[CHAINS[l]] for l in lab])
        legend = [(CHAIN_COLOURS[c], c) for c in CHAINS]
        spl_cols = [CHAIN_COLOURS[CHAINS[l]] for l in result.registration.order]
        names = [CHAINS[l] for l in result.registration.order]
    else:
        cols = np.full(n, CHAIN_COLOURS["trunk"], dtype=object)
        spl_cols, names = [], []
        if search is not None:
            for i, c in enumerate(search.chains):
                col = _INDEX_COLOURS[i % len(_INDEX_COLOURS)]
                cols[c.nodes] = col
                spl_cols.append(col)
                names.append(f"chain {i + 1}")
        legend = [(c, nm) for c, nm in zip(spl_cols, names)] + [(CHAIN_COLOURS["trunk"], "rest")]
    return cols, legend, spl_cols, names


def _principal_axes(Y: np.ndarray) -> np.ndarray:
    Yc = Y - Y.mean(axis=0)
    _, _, Vt = np.linalg.svd(Yc, full_matrices=False)
    # a fixed sign convention (largest |component| positive) keeps pictures stable
    s = np.sign(Vt[np.arange(Vt.shape[0]), np.argmax(np.abs(Vt), axis=1)])
    return Vt * s[:, None]


def _thin(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))


def _embedding_axes(fig, result, spec, max_points):
    emap = result.eigenmap
    Y = emap.embedding
    V = _principal_axes(Y)
    cols, legend, spl_cols, names = _node_colours(result)
    pick = _thin(len(Y), max_points)
    axes = []
    for j, comp in enumerate(((0, 1, 2), (3, 4, 5))):
        comp = tuple(c for c in comp if c < V.shape[0])
        if len(comp) < 3:
            break
        ax = fig.add_subplot(spec[j], projection="3d")
        Z = Y @ V[list(comp)].T
        ax.scatter(Z[pick, 0], Z[pick, 1], Z[pick, 2], c=list(cols[pick]), s=2, alpha=0.35,
                   depthshade=False, linewidths=0)
        if result.search is not None:
            for c, col in zip(result.search.chains, spl_cols):
                S = c.spline @ V[list(comp)].T
                ax.plot(S[:, 0], S[:, 1], S[:, 2], color=col, lw=3.0)
                ax.plot(S[-1:, 0], S[-1:, 1], S[-1:, 2], "o", color=col, ms=6)
        ax.set_title(f"eigenspace, principal directions {comp[0] + 1}-{comp[-1] + 1}", fontsize=9)
        ax.tick_params(labelsize=6)
        axes.append(ax)
    return axes, legend


def _chains_axes(fig, result, spec, max_points):
    emap = result.eigenmap
    # seen from the subject's front and from its left when registered, else along the axes
    views, names = ((12, -90), (12, 0)), (" (from -y)", " (from +x)")
    if result.ok and np.all(np.isfinite(result.registration.front)):
        f = result.registration.front
        az = float(np.degrees(np.arctan2(f[1], f[0])))
        views, names = ((12, az), (12, az + 90.0)), (" (subject's front)", " (subject's left)")
    P = emap.graph.voxels.centres
    cols, legend, _, _ = _node_colours(result)
    pick = _thin(len(P), max_points)
    lo, hi = P.min(axis=0), P.max(axis=0)
    mid, rad = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    axes = []
    for j, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(spec[j], projection="3d")
        ax.scatter(P[pick, 0], P[pick, 1], P[pick, 2], c=list(cols[pick]), s=3, alpha=0.25,
                   depthshade=False, linewidths=0)
        if result.ok and result.skeleton is not None:
            for name, curve in result.skeleton.curves.items():
                ax.plot(curve[:, 0], curve[:, 1], curve[:, 2], color="k", lw=2.0)
            Jt = result.skeleton.joints
            ax.scatter(Jt[:, 0], Jt[:, 1], Jt[:, 2], c="k", s=25, marker="o", depthshade=False)
        ax.set_xlim(mid[0] - rad, mid[0] + rad)
        ax.set_ylim(mid[1] - rad, mid[1] + rad)
        ax.set_zlim(mid[2] - rad, mid[2] + rad)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title("voxels by chain, skeleton" + names[j], fontsize=9)
        axes.append(ax)
    return axes, legend


def _legend(fig, legend):
    from matplotlib.lines import Line2D

    handles = [Line2D([0], [0], marker="o", color="w", markerfacecolor=c, markersize=8, label=l)
               for c, l in legend]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)


def _title(result) -> str:
    if result.ok:
        return f"registered: {result.voxels.count} voxels, {result.timings.get('total', 0):.2f} s"
    return f"rejected: {result.reason}"


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=fig.dpi)
    _plt().close(fig)
    return path


def plot_embedding(result, path, *, max_points: int = 8000) -> Path:
    """Save the embedding with its splines (two 3-D projections of the 6-D eigenspace)."""
    if result.eigenmap is None:
        raise ValueError("the frame was not embedded: nothing to plot")
    plt = _plt()
    fig = plt.figure(figsize=(11, 5.5), dpi=100)
    _, legend = _embedding_axes(fig, result, [fig.add_gridspec(1, 2)[0, i] for i in range(2)], max_points)
    fig.suptitle(_title(result), fontsize=10)
    _legend(fig, legend)
    return _save(fig, path)


def plot_chains(result, path, *, max_points: int = 12000) -> Path:
    """Save the voxels coloured by chain with the skeleton, front and side views."""
    if result.eigenmap is None:
        raise ValueError("the frame was not embedded: nothing to plot")
    plt = _plt()
    fig = plt.figure(figsize=(11, 6), dpi=100)
    gs = fig.add_gridspec(1, 2)
    _, legend = _chains_axes(fig, result, [gs[0, 0], gs[0, 1]], max_points)
    fig.suptitle(_title(result), fontsize=10)
    _legend(fig, legend)
    return _save(fig, path)


def plot_frame(result, path, *, max_points: int = 8000) -> Path:
    """Save embedding (top row) and chains in 3-D (bottom row) in one picture."""
    if result.eigenmap is None:
        raise ValueError("the frame was not embedded: nothing to plot")
    plt = _plt()
    fig = plt.figure(figsize=(12, 11), dpi=90)
    gs = fig.add_gridspec(2, 2)
    _embedding_axes(fig, result, [gs[0, 0], gs[0, 1]], max_points)
    _, legend = _chains_axes(fig, result, [gs[1, 0], gs[1, 1]], max_points)
    fig.suptitle(_title(result), fontsize=11)
    _legend(fig, legend)
    fig.tight_layout(rect=(0, 0.04, 1, 0.96))
    return _save(fig, path)
