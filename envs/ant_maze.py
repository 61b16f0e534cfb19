"""`ant_maze`: the ant of free_ant.py in the U-maze of GoalGAN / Sibling Rivalry (paper D.1).

Layout (rows are +y, columns +x; 1 = an 8 × 8 wall block, 's' = the start cell):

    1 1 1 1 1
    1 s 0 0 1
    1 1 1 0 1
    1 0 0 0 1
    1 1 1 1 1

Cell (i, j) is centred at (8j − 8, 8i − 8), so the start cell is centred at the origin (rllab's
MazeEnv convention, maze_size_scaling 8); the free space is x, y in [-4, 20]. The 18 blocks
are merged into 5 disjoint boxes with the same union (`merge_blocks`: two side columns of 5
blocks, bars of 3, 3 and 2 blocks): fewer geoms, fewer MJX collision pairs. The walls are 4
high (GoalGAN's maze_height 0.5 × scaling 8): the ant cannot jump over them.

Collisions (contype / conaffinity bits): bit 1 = floor, bit 2 = walls. Walls have contype 0,
conaffinity 2: they collide neither with the floor nor with each other, only with the ant
geoms whose contype has bit 2 — `wall_colliders`:

- "torso" (default): the torso sphere only. The torso centre φ(s) cannot enter a wall (it
  stays ≥ 0.25 − ~0.02 away); the legs can reach into a wall but never push on it.
- "torso_feet": the torso and the four feet, closer to rllab's all-geoms-collide ant;
  the leg capsules still collide with nothing. About 20 more sphere–box pairs per substep.

MJX checks every candidate pair each substep (floor–feet, floor–torso, wall–collider) but
keeps only the `max_contacts` (default 6) closest contacts — its `max_contact_points`
culling, top-k by signed distance after the narrow phase — so the constraint solver sees 6
contacts: 4 feet on the floor plus 2 walls (a corner) or the torso on the floor.
`max_contacts=0` keeps all candidates.

Start, health check and termination as in free_ant.py (the same constructor arguments:
reset noise on torso x, y and the joints by default; `done` latches once the ant is on its
back). Task: start in the start cell (reset noise ±0.1 on x, y); the target is uniform
over the free space at least `goal_margin` (default 0.5 = δ) from every wall, where the
torso centre can get within δ = 0.5 (it reaches ≈ 0.25 from a wall, ≈ 0.7 with
feet colliding). Eval goals: centres of the 2 × 2 cells of a 12 × 12 grid over [-4, 20]²
that lie in free space (112 cells; those next to a wall are 1.0 from it).
"""

import functools
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

from envs import base, geodesic
from envs.free_ant import DEFAULT_RESET_NOISE, HEALTHY_Z_RANGE, FreeAnt

LAYOUT = (
    (1, 1, 1, 1, 1),
    (1, "s", 0, 0, 1),
    (1, 1, 1, 0, 1),
    (1, 0, 0, 0, 1),
    (1, 1, 1, 1, 1),
)
SCALING = 8.0  # side of a maze cell
WALL_HEIGHT = 4.0
EVAL_CELL = 2.0
GEODESIC_CELL = 1.0  # corridors and walls are 8 wide


def merge_blocks(layout) -> list[tuple[int, int, int, int]]:
    """Disjoint rectangles (i0, i1, j0, j1) (inclusive cell ranges) covering the 1-cells.

    Runs of 1s along rows, stacked while the run below is identical; also along columns;
    the split with fewer rectangles wins (5 for the U-maze: 2 side columns, 3 horizontal bars).
    """
    grid = np.array([[c == 1 for c in row] for row in layout])

    def runs_then_stack(g):
        rects, open_ = [], {}
        for i, row in enumerate(g.tolist() + [[False] * g.shape[1]]):
            runs, j = set(), 0
            while j < len(row):
                if row[j]:
                    j1 = j
                    while j1 + 1 < len(row) and row[j1 + 1]:
                        j1 += 1
                    runs.add((j, j1))
                    j = j1 + 1
                else:
                    j += 1
            for run, i0 in list(open_.items()):
                if run not in runs:
                    rects.append((i0, i - 1) + run)
                    del open_[run]
            for run in runs:
                open_.setdefault(run, i)
        return rects

    by_rows = runs_then_stack(grid)
    by_cols = [(i0, i1, j0, j1) for (j0, j1, i0, i1) in runs_then_stack(grid.T)]
    return min(by_rows, by_cols, key=len)


def layout_start(layout) -> tuple[int, int]:
    return next((i, j) for i, row in enumerate(layout) for j, c in enumerate(row) if c == "s")


WALL_COLLIDERS = {"torso": ("torso_geom",),
                  "torso_feet": ("torso_geom", "left_foot_geom", "right_foot_geom",
                                 "third_foot_geom", "fourth_foot_geom")}


class AntMaze(FreeAnt):
    """Overrides: episode_length, goal_threshold, reset_noise, reset_noise_on,
    terminate_when_unhealthy, healthy_z_min, healthy_z_max, goal_margin, wall_colliders,
    max_contacts."""

    name = "ant_maze"

    def __init__(self, episode_length: int = 500, goal_threshold: float = 0.5,
                 reset_noise: float = DEFAULT_RESET_NOISE, reset_noise_on: str = "joints",
                 terminate_when_unhealthy: bool = True,
                 healthy_z_min: float = HEALTHY_Z_RANGE[0],
                 healthy_z_max: float = HEALTHY_Z_RANGE[1], goal_margin: float = 0.5,
                 wall_colliders: str = "torso", max_contacts: int = 6):
        self._goal_margin = base.check_range(self.name, "goal_margin", goal_margin, 0.0, 3.0)
        if wall_colliders not in WALL_COLLIDERS:
            raise ValueError(f"{self.name}: wall_colliders={wall_colliders!r} is not allowed; "
                             f"allowed: {', '.join(WALL_COLLIDERS)}")
        self._wall_colliders = WALL_COLLIDERS[wall_colliders]
        # 0 = no culling. Otherwise room for the 4 feet on the floor and >= 1 wall contact.
        self._max_contacts = base.check_range(self.name, "max_contacts", max_contacts, 0,
                                              integer=True)
        if 0 < self._max_contacts < 5:
            raise ValueError(f"{self.name}: max_contacts={max_contacts!r} is out of range; "
                             "allowed: 0 (no culling) or an integer >= 5")
        super().__init__(episode_length=episode_length, goal_threshold=goal_threshold,
                         reset_noise=reset_noise, reset_noise_on=reset_noise_on,
                         terminate_when_unhealthy=terminate_when_unhealthy,
                         healthy_z_min=healthy_z_min, healthy_z_max=healthy_z_max)
        centres, halves = base.wall_boxes(self.sys.mj_model)
        self._wall_centres, self._wall_halves = jnp.asarray(centres), jnp.asarray(halves)
        rows, cols = len(LAYOUT), len(LAYOUT[0])
        i0, j0 = layout_start(LAYOUT)
        # Free space: the inside of the outer ring of blocks, in world coordinates.
        self._lo = np.array([(1 - j0) * SCALING - SCALING / 2, (1 - i0) * SCALING - SCALING / 2],
                            np.float32)
        self._hi = np.array([(cols - 2 - j0) * SCALING + SCALING / 2,
                             (rows - 2 - i0) * SCALING + SCALING / 2], np.float32)

    def _model_xml(self):
        root = base.read_asset("ant.xml")
        worldbody = root.find("worldbody")
        i_s, j_s = layout_start(LAYOUT)
        for k, (i0, i1, j0, j1) in enumerate(merge_blocks(LAYOUT)):
            # Cell (i, j) spans [(j - j_s) * S - S/2, (j - j_s) * S + S/2] in x; rows are y.
            x = ((j0 + j1) / 2 - j_s) * SCALING
            y = ((i0 + i1) / 2 - i_s) * SCALING
            hx, hy = (j1 - j0 + 1) * SCALING / 2, (i1 - i0 + 1) * SCALING / 2
            ET.SubElement(worldbody, "geom", name=f"wall_{k}", type="box",
                          pos=f"{x} {y} {WALL_HEIGHT / 2}",
                          size=f"{hx} {hy} {WALL_HEIGHT / 2}",
                          contype="0", conaffinity="2", rgba="0.45 0.45 0.5 1")
        for geom in root.iter("geom"):
            if geom.get("name") in self._wall_colliders:
                geom.set("contype", str(int(geom.get("contype", "0")) | 2))
        if self._max_contacts > 0:
            # First in <custom>: MJX reads numeric_data[id] rather than numeric_data[adr[id]],
            # which is right only for the numeric with id 0 (or for size-1 numerics before it).
            numeric = ET.Element("numeric", name="max_contact_points",
                                 data=str(self._max_contacts))
            root.find("custom").insert(0, numeric)
        return root

    def sample_target(self, key):
        fallback = jnp.zeros(2)  # the start cell's centre (never needed in practice)
        return base.sample_by_rejection(key, self._lo + self._goal_margin,
                                        self._hi - self._goal_margin, self.is_feasible, fallback)

    def goal_bounds(self):
        return (np.asarray(self._lo + self._goal_margin, np.float32),
                np.asarray(self._hi - self._goal_margin, np.float32))

    def eval_goals(self) -> np.ndarray:
        cells = base.grid_centres(self._lo, self._hi, [EVAL_CELL] * 2)
        keep = np.asarray(jax.vmap(self.is_feasible)(jnp.asarray(cells)))
        return cells[keep]

    def is_feasible(self, goal):
        return base.in_free_space(goal, self._lo + self._goal_margin,
                                  self._hi - self._goal_margin, self._wall_centres,
                                  self._wall_halves, self._goal_margin)

    @functools.cache  # noqa: B019 (one table per env instance, built on first use)
    def geodesic_table(self):
        return geodesic.build(self._lo, self._hi, GEODESIC_CELL, np.asarray(self._wall_centres),
                              np.asarray(self._wall_halves))
