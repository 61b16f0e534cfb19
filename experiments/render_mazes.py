"""Draw each env's goal space from its MuJoCo model: walls, eval goals, start, goal region.

    python experiments/render_mazes.py [--out docs/img]

Walls are the model's own box geoms (`rerl_jax.plots.draw_walls`, through
`envs.base.wall_boxes`, which reads geom_pos / geom_size out of the compiled MjModel; run plots
draw mazes with the same code), point_nd's feasible set is its slide-joint ranges (jnt_range),
so the pictures show what the physics collides with. Eval goals are `env.eval_goals()`.
"""

import argparse
import os
import sys
import warnings

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402
from rerl_jax.plots import GOAL, START, WALL, draw_walls, patches, plt  # noqa: E402


def draw_goals_and_start(ax, env, title: str) -> None:
    goals = env.eval_goals()
    ax.scatter(goals[:, 0], goals[:, 1], s=9, c=GOAL, label=f"eval goals (K = {len(goals)})")
    starts = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 16))
    starts = np.asarray(starts.info["start"])  # φ(s_0) of 16 resets: the start distribution
    ax.scatter(starts[:, 0], starts[:, 1], s=60, marker="*", c=START, label="start")
    ax.set_title(title, fontsize=10)
    ax.set_aspect("equal")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8, frameon=False)


def render_ant_maze(ax) -> None:
    from envs.ant_maze import LAYOUT, SCALING, layout_start

    env = envs.make("ant_maze")
    draw_walls(ax, env)
    i_s, j_s = layout_start(LAYOUT)
    # The 8 × 8 layout cells, to show the 18 blocks that the 5 boxes merge.
    for k in range(len(LAYOUT) + 1):
        edge = (k - 0.5 - j_s) * SCALING
        ax.axvline(edge, color="white", linewidth=0.4, linestyle=":")
        ax.axhline((k - 0.5 - i_s) * SCALING, color="white", linewidth=0.4, linestyle=":")
    draw_goals_and_start(ax, env, "ant_maze: U-maze, 18 blocks of 8×8 as 5 boxes")
    ax.set_xlim(-12, 28)
    ax.set_ylim(-12, 28)


def render_point_maze(ax) -> None:
    env = envs.make("point_maze")
    draw_walls(ax, env)
    draw_goals_and_start(ax, env, "point_maze: multi-path maze, free area [-5, 5]²")
    ax.set_xlim(-7, 7)
    ax.set_ylim(-7, 7)


def render_free_ant(ax) -> None:
    env = envs.make("free_ant")
    ax.add_patch(patches.Rectangle((-5, -5), 10, 10, fill=False, edgecolor=WALL,
                                   linestyle="--", label="goal space"))
    draw_goals_and_start(ax, env, "free_ant: no walls, goals in [-5, 5]²")
    ax.set_xlim(-6, 6)
    ax.set_ylim(-6, 6)


def render_point_nd(ax) -> None:
    env = envs.make("point_nd", n_dims=2)
    lo, hi = env.sys.mj_model.jnt_range[:2].T  # the physics' own limits on x and y
    ax.add_patch(patches.Rectangle((-5, -5), 10, 10, facecolor="0.85", edgecolor="none"))
    ax.add_patch(patches.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1],
                                   facecolor="white", edgecolor=WALL))
    draw_goals_and_start(ax, env, "point_nd (N = 2): feasible [-5,5]×[-1,1] in [-5,5]²")
    ax.set_xlim(-5.5, 5.5)
    ax.set_ylim(-5.5, 5.5)


RENDERERS = {"ant_maze": render_ant_maze, "point_maze": render_point_maze,
             "free_ant": render_free_ant, "point_nd": render_point_nd}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="docs/img", help="output folder for the PNGs")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*Brax System.*")
    os.makedirs(args.out, exist_ok=True)
    for name, render in RENDERERS.items():
        fig, ax = plt.subplots(figsize=(4.6, 5.0), dpi=120)
        render(ax)
        fig.tight_layout()
        path = os.path.join(args.out, f"{name}.png")
        fig.savefig(path)
        plt.close(fig)
        print(path)


if __name__ == "__main__":
    main()
