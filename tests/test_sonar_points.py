"""Where an AUV's contacts land on the level plane: the simulator's sonar physics against the USV's projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard_auv.cfar import cfar_detect, contacts
from onboard_auv.config import CfarConfig
from onboard_usv.registration_config import SubmapConfig
from onboard_usv.sonar import echo_starts, sonar_points
from protocol.contacts import encode_contacts
from protocol.geometry import Extrinsic, rotation_rpy
from protocol.message import KeyframeMessage
from protocol.message import SonarGeometry as WireGeometry
from tools.sim.config import SonarSimConfig
from tools.sim.sonar import SonarGeometry, render_ping
from tools.sim.world import Circle, Prism, World
from tools.sim.worlds import rect

MOUNT = Extrinsic(0.6, 0.0, 0.1, 0.0, math.radians(10.0), 0.0)  # the simulated AUVs' sonar, tilted 10 deg down


def _message(footprint: Circle | rect, pitch_rad: float) -> KeyframeMessage:  # type: ignore[valid-type]
    """One keyframe of an AUV at 2 m depth, pitched `pitch_rad`, pinging one structure with the simulated M750d."""
    world = World("one", 0, 8.0, (Prism("structure", footprint, -8.0, 3.0),), (-50.0, -50.0, 50.0, 50.0))
    cfg = SonarSimConfig()
    geom = SonarGeometry.from_config(cfg)
    body = rotation_rpy(0.0, pitch_rad, 0.0)
    origin = body @ np.array([MOUNT.x, MOUNT.y, MOUNT.z]) + np.array([0.0, 0.0, -2.0])
    img = render_ping(world, origin, body @ MOUNT.rotation(), 0.0, geom, cfg, np.random.default_rng(1))
    cells = contacts(cfar_detect(img, CfarConfig()))
    sonar = WireGeometry(tuple(geom.bearings_rad.tolist()), geom.range_resolution, geom.n_ranges, MOUNT)
    return KeyframeMessage(1, 0, 0.0, (0.0, 0.0, -2.0, 0.0, pitch_rad, 0.0), np.eye(3), encode_contacts(cells, img.shape), sonar)


def _beyond_face(shape: str, pitch_deg: float, elevation: str) -> float:
    """How far behind the face of a wall or a pylon (radius 1.5 m) 15 m ahead of the sonar the contacts within 30
    deg of the bow land (median, m; negative: in front of it, too close)."""
    ahead = MOUNT.x + 15.0
    centre = np.array([ahead + 1.5, 0.0])
    footprint = rect(ahead, -30.0, ahead + 3.0, 30.0) if shape == "wall" else Circle(float(centre[0]), 0.0, 1.5)
    pts = sonar_points(_message(footprint, math.radians(pitch_deg)), SubmapConfig(sonar_elevation=elevation))
    near = np.abs(np.arctan2(pts[:, 1], pts[:, 0] - MOUNT.x)) < math.radians(30.0)
    assert near.sum() > 50
    depth = pts[near, 0] - ahead if shape == "wall" else 1.5 - np.hypot(*(pts[near] - centre).T)
    return float(np.median(depth))


@pytest.mark.parametrize("shape", ["wall", "pylon"])
def test_a_vertical_surface_lands_where_it_stands_on_the_level_plane(shape: str) -> None:
    """The leading edges of the contacts' runs lie on the surface within 4 cm, where the fan's axis puts them 1-2 %
    of the range too close."""
    assert abs(_beyond_face(shape, 0.0, "leading_edge")) < 0.04
    assert _beyond_face(shape, 0.0, "centre") < -0.1


@pytest.mark.parametrize("shape", ["wall", "pylon"])
def test_a_pitched_body_keeps_the_surface_where_it_stands(shape: str) -> None:
    """Nose 3 deg up, the fan's ray nearest the horizontal 7 deg above its axis: the surface still within 5 cm (the
    echo then starts on both sides of the horizontal ray and its run a little early)."""
    assert abs(_beyond_face(shape, -3.0, "leading_edge")) < 0.05


def test_a_run_of_contacts_along_a_beam_starts_where_its_first_contact_is() -> None:
    cells = np.array([[10, 0], [11, 0], [14, 0], [30, 0], [12, 1], [13, 1], [10, 2]])
    np.testing.assert_array_equal(echo_starts(cells, 2), [10, 10, 10, 30, 12, 12, 10])
    np.testing.assert_array_equal(echo_starts(cells, 1), [10, 10, 14, 30, 12, 12, 10])
