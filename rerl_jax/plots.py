"""PNG figures of a run: learning curves, goals over the maze, success heat-maps, rollouts.

Mazes are drawn from the env's own MuJoCo model (`envs.base.wall_boxes`; point_nd's feasible
set from its joint ranges), so the pictures show what the physics collides with. Goal spaces
with more than two dimensions (point_nd with N > 2) are drawn in their first two dimensions,
and the figures say so. Every function writes one PNG and returns its path.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: never needs a display
import matplotlib.patches as patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

WALL, GOAL, START = "0.35", "tab:blue", "tab:red"
LABELS = {"env_steps": "environment steps", "wall_clock": "wall-clock time (s)",
          "eval_success": "eval success rate (reaching g*)",
          "success": "training success rate (reaching g*)",
          "intrinsic_success": "intrinsic success (reaching the proposed goal g)",
          "eval_terminated": "eval episodes ended by a fall",
          "eval_fell_before_success": "eval episodes that fell before reaching g*",
          "eval_fell_after_success": "eval episodes that fell after reaching g*",
          "eval_fall_time": "time of the fall (share of the episode)",
          "eval_fall_distance": "distance to g* at a fall before reaching it",
          "eval_fall_upside_down": "falls with the torso upside down (share of falls)",
          "eval_fall_too_low": "falls with the torso too low (share of falls)",
          "eval_fall_too_high": "falls with the torso too high (share of falls)",
          "eval_fall_diverged": "falls of a diverged solver (share of falls)"}


# --- the maze -----------------------------------------------------------------------------------


def draw_walls(ax, env, zorder: float = 1.0) -> None:
    """The env's wall boxes (the model's `wall*` box geoms) as grey rectangles."""
    from envs import base  # noqa: PLC0415

    centres, halves = base.wall_boxes(env.sys.mj_model)
    for (x, y), (hx, hy) in zip(centres, halves, strict=True):
        ax.add_patch(patches.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, facecolor=WALL,
                                       edgecolor="white", linewidth=1.0, zorder=zorder))


def draw_goal_space(ax, env) -> None:
    """Walls, or for wall-less envs the goal region's outline; equal aspect, sensible limits."""
    name = getattr(env, "name", "")
    if name == "point_nd":
        lo, hi = env.sys.mj_model.jnt_range[:2].T  # the physics' own limits on x and y
        ax.add_patch(patches.Rectangle((-5, -5), 10, 10, facecolor="0.85", edgecolor="none",
                                       zorder=0))
        ax.add_patch(patches.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1],
                                       facecolor="white", edgecolor=WALL, zorder=0.5))
    elif name == "free_ant":
        ax.add_patch(patches.Rectangle((-5, -5), 10, 10, fill=False, edgecolor=WALL,
                                       linestyle="--", zorder=3))
    else:
        draw_walls(ax, env, zorder=3)  # above heat-map cells
    (x0, x1), (y0, y1) = maze_limits(env)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def maze_limits(env) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits that show the env's whole goal space (and its walls)."""
    from envs import base  # noqa: PLC0415

    name = getattr(env, "name", "")
    if name == "point_nd":
        return (-5.5, 5.5), (-5.5, 5.5)
    if name == "free_ant":
        return (-6.0, 6.0), (-6.0, 6.0)
    centres, halves = base.wall_boxes(env.sys.mj_model)
    goals = np.asarray(env.eval_goals())[:, :2]
    lo = goals.min(0) - 1.0
    hi = goals.max(0) + 1.0
    if len(centres):
        lo = np.minimum(lo, (centres - halves).min(0))
        hi = np.maximum(hi, (centres + halves).max(0))
    pad = 0.02 * (hi - lo)
    return (float(lo[0] - pad[0]), float(hi[0] + pad[0])), (float(lo[1] - pad[1]),
                                                            float(hi[1] + pad[1]))


def dims_note(env) -> str:
    """' (first 2 of N dims)' for goal spaces with more than two dimensions, else ''."""
    size = int(env.goal_size)
    return f" (first 2 of {size} dims shown)" if size > 2 else ""


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- learning curves -------------------------------------------------------------------------


def _xy(rows: list[dict], x: str, y: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(r[x], r[y]) for r in rows if x in r and y in r
           and r[y] is not None and not (isinstance(r[y], float) and math.isnan(r[y]))]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts, np.float64)
    return a[:, 0], a[:, 1]


def _draw_group(ax, label: str, runs: list[list[dict]], x: str, y: str) -> None:
    curves = [c for c in (_xy(rows, x, y) for rows in runs) if len(c[0])]
    if not curves:
        return
    if len(curves) == 1:
        ax.plot(*curves[0], marker="." if len(curves[0][0]) < 30 else None, label=label)
        return
    # Seeds: interpolate onto a common x grid over the range every seed covers.
    lo = max(c[0][0] for c in curves)
    hi = min(c[0][-1] for c in curves)
    if hi <= lo:
        grid = curves[0][0]
    else:
        grid = np.linspace(lo, hi, max(len(c[0]) for c in curves))
    ys = np.stack([np.interp(grid, cx, cy) for cx, cy in curves])
    mean, std = ys.mean(0), ys.std(0)
    (line,) = ax.plot(grid, mean, label=f"{label} (mean ± std, {len(curves)} seeds)")
    ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2)



def _wrap(text: str, width: int = 55) -> str:
    """Long titles on several lines, so that none is cut at the figure's edge."""
    return "\n".join(textwrap.fill(line, width) for line in text.split("\n"))

def plot_curves(groups: dict[str, list[list[dict]]], path, *, x: str = "env_steps",
                y: str = "eval_success", title: str = "") -> Path:
    """One line per label; several row lists under one label (seeds) -> mean ± std band.

    Rows are metric rows (`RunDir.rows()`); rows without `y` (chunks without evaluation)
    are skipped.
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, runs in groups.items():
        _draw_group(ax, label, runs, x, y)
    ax.set_xlabel(LABELS.get(x, x))
    ax.set_ylabel(LABELS.get(y, y))
    if "success" in y:
        ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    ax.set_title(_wrap(title or f"{LABELS.get(y, y)} vs {LABELS.get(x, x)}"), fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_learning_curve(rows: list[dict], path, *, title: str = "") -> Path:
    """Success (eval against g*, training, intrinsic) vs env steps and vs wall-clock."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, x in zip(axes, ("env_steps", "wall_clock"), strict=True):
        for y, style in (("eval_success", "-"), ("success", "--"),
                         ("intrinsic_success", ":")):
            xs, ys = _xy(rows, x, y)
            if len(xs):
                ax.plot(xs, ys, style, marker="." if len(xs) < 30 else None,
                        label=LABELS[y])
        ax.set_xlabel(LABELS[x])
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.set_title(f"success vs {LABELS[x]}", fontsize=10)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(_wrap(title or "learning curve", 80), fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


# --- goals, heat-maps, rollouts -----------------------------------------------------------


def plot_goals(env, snapshots: list[tuple[int, dict]], path, *, num_panels: int = 4,
               title: str = "") -> Path:
    """Proposed goals (●) and anti-goals (×) over the maze, coloured by region, at up to
    `num_panels` points in training (paper Fig. 6, 10, 12). `snapshots` are
    (chunk, {goals (B, G), anti_goals (B, G), region_ids (B,), env_steps}) pairs."""
    snapshots = [s for s in snapshots if "goals" in s[1]]
    if not snapshots:
        raise ValueError("no goal snapshots to draw")
    picks = sorted({round(i) for i in np.linspace(0, len(snapshots) - 1,
                                                  min(num_panels, len(snapshots)))})
    fig, axes = plt.subplots(1, len(picks), figsize=(4.2 * len(picks), 4.6), squeeze=False)
    num_regions = max(int(np.max(s[1]["region_ids"])) + 1 for s in snapshots)
    colours = plt.get_cmap("tab10")
    for ax, i in zip(axes[0], picks, strict=True):
        chunk, data = snapshots[i]
        draw_goal_space(ax, env)
        goals, anti, regions = (np.asarray(data[k]) for k in ("goals", "anti_goals",
                                                               "region_ids"))
        for n in range(num_regions):
            sel = regions == n
            if not sel.any():
                continue
            colour = colours(n % 10)
            ax.scatter(goals[sel, 0], goals[sel, 1], s=14, color=colour, zorder=4)
            ax.scatter(anti[sel, 0], anti[sel, 1], s=18, marker="x", color=colour,
                       alpha=0.7, zorder=4)
        steps = int(data.get("env_steps", 0))
        ax.set_title(f"after {steps:,} env steps (chunk {chunk})", fontsize=9)
    handles = [patches.Patch(color=colours(n % 10)) for n in range(num_regions)]
    labels = [f"region {n}" for n in range(num_regions)]
    handles += [plt.Line2D([], [], marker="o", color="0.3", linestyle=""),
                plt.Line2D([], [], marker="x", color="0.3", linestyle="")]
    labels += ["goal g", "anti-goal ḡ"]
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 8), fontsize=8,
               frameon=False)
    fig.suptitle(_wrap((title or "proposed goals and anti-goals, coloured by region")
                       + dims_note(env), 80), fontsize=11)
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    return _save(fig, path)


def _cell_sizes(goals: np.ndarray) -> tuple[float, float]:
    sizes = []
    for d in range(2):
        values = np.unique(np.round(goals[:, d], 5))
        gaps = np.diff(values)
        sizes.append(float(gaps.min()) if len(gaps) else 1.0)
    return sizes[0], sizes[1]


def plot_heatmap(env, goals, success, path, *, title: str = "") -> Path:
    """Eval success per grid cell of the maze (paper Fig. 6, 11, 13): one square per eval
    goal (the centres of the env's grid over its free cells), coloured by success; goals that
    share (x, y) in higher-dimensional goal spaces are averaged."""
    goals = np.asarray(goals, np.float64)
    success = np.asarray(success, np.float64)
    cells: dict[tuple[float, float], list[float]] = {}
    for g, s in zip(goals, success, strict=True):
        cells.setdefault((round(g[0], 5), round(g[1], 5)), []).append(s)
    wx, wy = _cell_sizes(goals)
    fig, ax = plt.subplots(figsize=(5.6, 5.0))
    cmap = plt.get_cmap("RdYlGn")
    for (x, y), values in cells.items():
        ax.add_patch(patches.Rectangle((x - wx / 2, y - wy / 2), wx, wy,
                                       facecolor=cmap(float(np.mean(values))),
                                       edgecolor="white", linewidth=0.5, zorder=1))
    draw_goal_space(ax, env)
    mappable = plt.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(0, 1))
    fig.colorbar(mappable, ax=ax, shrink=0.8, label="success rate of episodes aimed here")
    ax.set_title(_wrap((title or f"eval success per cell (mean {success.mean():.2f})")
                       + dims_note(env)), fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_trajectories(env, achieved, targets, path, *, success=None, title: str = "") -> Path:
    """Rollouts top-down over the maze: achieved goals φ(s_t) (E, T+1, G) as lines from a
    dot at the start to the target g* (E, G) as a star, green if the episode succeeded."""
    achieved, targets = np.asarray(achieved), np.asarray(targets)
    fig, ax = plt.subplots(figsize=(5.6, 5.4))
    draw_goal_space(ax, env)
    colours = plt.get_cmap("tab20")
    for e in range(len(achieved)):
        colour = colours(e % 20)
        ax.plot(achieved[e, :, 0], achieved[e, :, 1], color=colour, linewidth=1.2, zorder=4)
        ax.scatter(achieved[e, 0, 0], achieved[e, 0, 1], s=12, color=colour, zorder=5)
        hit = success is not None and bool(np.asarray(success)[e])
        ax.scatter(targets[e, 0], targets[e, 1], s=90, marker="*", zorder=6,
                   color=colour, edgecolor="green" if hit else "black", linewidth=1.0)
    rate = "" if success is None else f", {np.mean(success):.0%} reached g*"
    ax.set_title(_wrap((title or f"policy rollouts (● start, ★ target g*{rate})")
                       + dims_note(env)), fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
