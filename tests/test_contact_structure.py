"""``benchmarks.contact_structure``: contacts classified against a world by where they land at the true pose."""

from __future__ import annotations

import numpy as np

from benchmarks.contact_structure import SampledPing, makeup, placement_errors
from onboard_auv.config import CfarConfig
from onboard_usv.registration_config import SubmapConfig
from protocol.geometry import Extrinsic
from protocol.message import SonarGeometry
from tools.sim.world import Circle, Prism, World
from tools.sim.worlds import rect

BEARINGS = np.linspace(-1.0, 1.0, 64)
RES_M = 0.05


def _cell(range_m: float, bearing: float) -> tuple[int, int]:
    return int(round(range_m / RES_M)), int(np.argmin(np.abs(BEARINGS - bearing)))


def test_contacts_on_a_piling_on_clutter_and_on_open_seabed_are_told_apart() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(1, 4, (400, 64)).astype(np.uint8)
    echoes = {"piling": _cell(10.0, 0.0), "rock": _cell(10.0, 0.8), "seabed": _cell(15.0, -0.5)}
    for r, b in echoes.values():
        image[r : r + 2, b] = 250
    heading = 0.3  # the AUV's true pose: at (5, -2), 2 m deep, yawed 0.3 rad
    rot = np.array([[np.cos(heading), -np.sin(heading), 0.0], [np.sin(heading), np.cos(heading), 0.0], [0.0, 0.0, 1.0]])
    body = np.array([5.0, -2.0, -2.0])

    def at(range_m: float, bearing: float) -> tuple[float, float]:  # sonar frame (x forward, y left; bearing to starboard)
        x, y, _ = rot @ np.array([range_m * np.cos(bearing), -range_m * np.sin(bearing), 0.0]) + body
        return float(x), float(y)

    world = World(
        "test",
        0,
        10.0,
        (
            Prism("piling", Circle(*at(10.4, 0.0), 0.3), -10.0, 3.0),
            Prism("rock", Circle(*at(10.3, 0.8), 0.4), -4.0, -1.5, bottom=True),  # seabed clutter
            Prism("deck", Circle(*at(15.0, -0.5), 1.0), 1.5, 3.0),  # above the AUV's depth band: not what it sees
        ),
        (-50.0, -50.0, 50.0, 50.0),
    )
    ping = SampledPing(image, SonarGeometry(tuple(BEARINGS.tolist()), RES_M, 400, Extrinsic()), 0.0, body, rot)
    m = makeup([ping], world, CfarConfig(), near_m=1.0)
    assert m.pings == 1 and m.contacts_mean == 6
    assert m.on_structure == m.on_clutter == m.elsewhere == 1 / 3
    assert m.structure_mean == 2 and m.kbit_mean > 0


def test_where_contacts_land_is_measured_against_the_surface_a_level_ray_meets() -> None:
    """A two-cell echo starting 10 m out along the bow, from a wall whose face is 10 m ahead: its leading edge lies on
    the face, and placed at its own range the echo's second cell lies one cell behind it."""
    rng = np.random.default_rng(0)
    image = rng.integers(1, 4, (400, 64)).astype(np.uint8)
    r, b = _cell(10.0, 0.0)
    image[r : r + 2, b] = 250
    world = World("test", 0, 10.0, (Prism("wall", rect(10.0, -20.0, 12.0, 20.0), -10.0, 3.0),), (-50.0, -50.0, 50.0, 50.0))
    geometry = SonarGeometry(tuple(BEARINGS.tolist()), RES_M, 400, Extrinsic())
    ping = SampledPing(image, geometry, 0.0, np.array([0.0, 0.0, -2.0]), np.eye(3))
    bow = BEARINGS[b]
    face = 10.0 / np.cos(bow)  # along the beam
    placements = {name: SubmapConfig(sonar_elevation=name) for name in ("leading_edge", "centre")}
    errors = placement_errors([ping], world, CfarConfig(), placements, 1.0)
    lead, centre = errors["leading_edge"], errors["centre"]
    np.testing.assert_allclose(lead, [r * RES_M - face] * 2, atol=1e-5)  # bearings on the wire: 0.01 deg
    np.testing.assert_allclose(np.sort(centre), [r * RES_M - face, (r + 1) * RES_M - face], atol=1e-5)
