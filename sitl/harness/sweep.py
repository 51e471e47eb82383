"""Seeded random landing scenarios beyond the paper's two cases (heading, speed, path, start distance)."""

from __future__ import annotations

import math
import random
from typing import Any

from sitl.scenario import Scenario, scenario_from_dict


def random_scenario(seed: int, max_speed_m_s: float = 5.0, max_start_distance_m: float = 60.0,
                    paths: tuple[str, ...] = ("straight", "circle", "figure_eight")) -> Scenario:
    """One randomised variant: platform heading 0-360 deg, speed 0-max, a path from ``paths``, the vehicle
    starting 10-max m away (horizontal), 8-25 m up, flying 0-3 m/s in a random direction."""
    rng = random.Random(f"sweep:{seed}")
    path = rng.choice(paths)
    speed = rng.uniform(0.0, max_speed_m_s)
    heading = rng.uniform(0.0, 360.0)
    roof = rng.uniform(0.5, 2.5)
    size = rng.uniform(15.0, 30.0)
    px, py = rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0)
    d = rng.uniform(10.0, max_start_distance_m)
    bearing = rng.uniform(0.0, 2.0 * math.pi)
    vx, vy = px + d * math.cos(bearing), py + d * math.sin(bearing)
    vz = rng.uniform(8.0, 25.0)
    vs, vh = rng.uniform(0.0, 3.0), rng.uniform(0.0, 2.0 * math.pi)
    data: dict[str, Any] = {
        "name": f"sweep_{seed}",
        "duration_s": 90.0,
        "vehicle": {"initial_position_m": [vx, vy, vz],
                    "initial_velocity_m_s": [vs * math.cos(vh), vs * math.sin(vh), 0.0],
                    "initial_yaw_deg": rng.uniform(-180.0, 180.0)},
        "platform": {"path": path, "initial_position_m": [px, py, roof], "speed_m_s": speed,
                     "heading_deg": heading, "size_m": size},
        "disturbance": {"moments": "paper_eq19"},
        "sensors": {"noise": True},
        "mission": {"vision": False},
    }
    return scenario_from_dict(data, f"<sweep seed {seed}>")
