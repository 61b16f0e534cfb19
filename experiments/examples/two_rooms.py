"""A user's own maze in a few lines: two rooms joined by a door, on the point maze's physics.

    python experiments/examples/two_rooms.py --method her      # = rerl-jax train --env two_rooms

`point_maze`'s free area [-5, 5]² and outer walls, its inner walls removed and one wall at
x = 0 with a door at y ∈ [-1, 1]; the point starts in the left room. Walls are the box geoms
named wall*, so feasibility (targets, eval goals) follows the new walls by itself.
"""

import sys
import xml.etree.ElementTree as ET

import jax.numpy as jnp

import envs
from envs.point_maze import PointMaze


class TwoRooms(PointMaze):
    """Overrides as point_maze's: episode_length, goal_threshold, reset_noise."""

    name = "two_rooms"

    def _model_xml(self):
        root = super()._model_xml()
        world = root.find("worldbody")
        for geom in world.findall("geom"):
            if geom.get("name", "").startswith("wall_inner"):
                world.remove(geom)
        for name, y in (("wall_split_low", -3.0), ("wall_split_high", 3.0)):
            ET.SubElement(world, "geom", name=name, type="box", pos=f"0 {y} 0",
                          size="0.5 2 0.5", conaffinity="1")
        return root

    def _initial_q_qd(self, key):
        q, qd = super()._initial_q_qd(key)
        return q + jnp.array([-3.0, 0.0]), qd  # the left room's centre


envs.register_env("two_rooms", TwoRooms, overwrite=True)

if __name__ == "__main__":
    from rerl_jax import cli

    sys.exit(cli.main(["train", "--env", "two_rooms", *sys.argv[1:]]))
