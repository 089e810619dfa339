"""The closed sets of values the command line offers, as Enums typer lists in ``--help`` and checks.

Each mirrors its source of truth (named in its docstring); a test holds them equal.
"""

from __future__ import annotations

from enum import StrEnum


class Environment(StrEnum):
    """Simulated environments (tools.sim.worlds.ENVIRONMENTS)."""

    bridge = "bridge"
    waterfront = "waterfront"
    harbor = "harbor"


class Sensor(StrEnum):
    """Decodable sensors (tools.decode.CHANNEL)."""

    velodyne = "velodyne"
    oculus = "oculus"
    dvl = "dvl"
    imu = "imu"
    mavlink = "mavlink"


class Solver(StrEnum):
    """Merged-graph solvers (usv.graph.solver)."""

    isam2 = "isam2"
    batch = "batch"


class RoleChoice(StrEnum):
    """Robot roles (drivers.source.Role)."""

    usv = "usv"
    auv = "auv"


class Realism(StrEnum):
    """Simulator realism presets (sim.realism)."""

    field = "field"
    ideal = "ideal"
