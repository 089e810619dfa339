"""What the AUVs' sonar contacts are made of, against the simulated world's ground truth: per sampled ping, the
contact count, the encoded contacts' size, and the fraction of contacts that lie on a structure (within
``--near-m`` of a structure's footprint at the AUV's depth, horizontally, at the AUV's true pose), on seabed
clutter (rocks, riprap: ``bottom`` prisms) or on neither (seabed and speckle).

Run: python -m benchmarks.contact_structure MISSION.mcap --env harbor --seed 0 [--realism field] [--every-s 3]
[--config CFG.yaml ...] [--seabed-strength S ...]  (each ``--config`` is one setting of the ``auv.cfar`` section,
after the default one; each ``--seabed-strength`` the same pings rendered again under another seabed)
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.field_table import machine
from drivers import oculus
from drivers.replay import ReplaySource
from drivers.topics import OCULUS_RAW, robot_topic
from onboard_auv.cfar import cfar_detect, contacts
from onboard_auv.config import CfarConfig
from onboard_usv.registration_config import SubmapConfig
from onboard_usv.sonar import level_points
from protocol.contacts import encode_contacts
from protocol.geometry import FloatArray, rpy_from_rotation, transform_points_2d
from protocol.message import SonarGeometry
from tools.config import load_config
from tools.sim.config import SimConfig
from tools.sim.sonar import SonarGeometry as SimSonarGeometry
from tools.sim.sonar import render_ping
from tools.sim.world import World
from tools.sim.worlds import build_world


@dataclass(frozen=True, slots=True)
class SampledPing:
    """One ping kept for measuring: its image, geometry, and the sonar's true pose in the world."""

    image: np.ndarray
    geometry: SonarGeometry
    t_s: float
    body_xyz: FloatArray  # the AUV's true position (3,), z up
    rotation: FloatArray  # body-to-world 3 x 3


@dataclass(frozen=True, slots=True)
class ContactMakeup:
    """Contacts of the sampled pings under one CFAR setting."""

    pings: int
    contacts_mean: float
    contacts_p90: float
    kbit_mean: float
    structure_mean: float  # contacts on a structure per ping
    on_structure: float  # fractions of all contacts
    on_clutter: float
    elsewhere: float


def sample_pings(mission: Path, every_s: float) -> list[SampledPing]:
    """Every AUV's pings at least ``every_s`` apart, each with the AUV's ground-truth pose at the ping's time."""
    src = ReplaySource([mission])
    auvs = [r for r, role in src.info.roles.items() if role == "auv"]
    truths = src.ground_truths(auvs)
    out: list[SampledPing] = []
    for robot in auvs:
        truth = truths[robot]
        t_truth = np.array([g.t_ns for g in truth], dtype=np.float64) * 1e-9
        xyz = np.array([g.xyz for g in truth])
        quat = np.array([g.quat_xyzw for g in truth])
        ext = src.info.extrinsic(robot, "oculus")
        last = -np.inf
        for msg in src.select([robot_topic(robot, OCULUS_RAW)]):
            t = msg.log_time * 1e-9
            if t - last < every_s or t < t_truth[0] or t > t_truth[-1]:
                continue
            ping = oculus.decode_message(msg.data)
            if not isinstance(ping, oculus.OculusPing) or not ping.image.any():
                continue
            last = t
            k = int(np.clip(np.searchsorted(t_truth, t), 1, len(t_truth) - 1))
            k = k if abs(t_truth[k] - t) < abs(t_truth[k - 1] - t) else k - 1
            geometry = SonarGeometry(tuple(ping.bearings_rad.tolist()), ping.range_resolution, ping.n_ranges, ext)
            out.append(SampledPing(ping.image, geometry, t, xyz[k], Rotation.from_quat(quat[k]).as_matrix()))
    return out


def rerendered(pings: list[SampledPing], world: World, seabed_strength: float, seed: int = 0) -> list[SampledPing]:
    """The pings rendered again at their true poses by the simulator's sonar model with ``seabed_strength`` and its
    default sonar settings otherwise (those of a mission simulated with the default config): the same places
    under a brighter or darker seabed."""
    cfg = SimConfig().sonar.model_copy(update={"seabed_strength": seabed_strength})
    geom = SimSonarGeometry.from_config(cfg)
    rng = np.random.default_rng(seed)
    out = []
    for p in pings:
        ext = p.geometry.extrinsic
        origin = p.body_xyz + p.rotation @ np.array([ext.x, ext.y, ext.z])
        image = render_ping(world, origin, p.rotation @ ext.rotation(), p.t_s, geom, cfg, rng)
        out.append(replace(p, image=image))
    return out


def makeup(pings: list[SampledPing], world: World, cfg: CfarConfig, near_m: float) -> ContactMakeup:
    """Detect, encode and classify the contacts of every sampled ping under ``cfg``."""
    counts, bits = [], []
    structure = clutter = total = 0
    for p in pings:
        cells = contacts(cfar_detect(p.image, cfg))
        counts.append(len(cells))
        bits.append(8 * len(encode_contacts(cells, p.image.shape)))
        if len(cells) == 0:
            continue
        world_xyz = p.geometry.body_points(cells) @ p.rotation.T + p.body_xyz
        xy, z_m = world_xyz[:, :2], float(p.body_xyz[2])
        z = (z_m - 3.0, z_m + 3.0)  # what the vertical fan reaches at a few metres' range
        d_struct = world.horizontal_distance(xy, z, p.t_s, exclude_bottom=True)
        d_all = world.horizontal_distance(xy, z, p.t_s)
        on_s = d_struct <= near_m
        structure += int(on_s.sum())
        clutter += int(((d_all <= near_m) & ~on_s).sum())
        total += len(cells)
    n = max(total, 1)
    return ContactMakeup(
        len(pings),
        float(np.mean(counts)) if counts else 0.0,
        float(np.percentile(counts, 90)) if counts else 0.0,
        float(np.mean(bits)) / 1e3 if bits else 0.0,
        structure / max(len(pings), 1),
        structure / n,
        clutter / n,
        (total - structure - clutter) / n,
    )


def placement_errors(
    pings: list[SampledPing], world: World, cfar: CfarConfig, placements: Mapping[str, SubmapConfig], within_m: float
) -> dict[str, FloatArray]:
    """Per placement (a name and the `SubmapConfig` whose `sonar_elevation` places the contacts), how far behind the
    structure it lies on each contact lands (m; negative: in front of it), placed by `onboard_usv.sonar.level_points`
    at the ping's true roll and pitch: its horizontal distance from the sonar, less that of the first structure a
    level ray along the same bearing meets at the sonar's depth. Contacts more than `within_m` from that structure
    (another one, the seabed, speckle) are left out."""
    out: dict[str, list[FloatArray]] = {name: [] for name in placements}
    for p in pings:
        cells = contacts(cfar_detect(p.image, cfar))
        if len(cells) == 0:
            continue
        roll, pitch, yaw = rpy_from_rotation(p.rotation)
        ext = p.geometry.extrinsic
        sensor = p.body_xyz + p.rotation @ np.array([ext.x, ext.y, ext.z])
        body = (float(p.body_xyz[0]), float(p.body_xyz[1]), yaw)
        for name, submaps in placements.items():
            pts = transform_points_2d(body, level_points(cells, p.geometry, roll, pitch, submaps))
            rel = pts - sensor[:2]
            dist = np.hypot(rel[:, 0], rel[:, 1])
            ok = dist > 0.1
            dirs = np.column_stack((rel[ok] / dist[ok, None], np.zeros(ok.sum())))
            hits = world.cast(np.broadcast_to(sensor, dirs.shape), dirs, p.t_s, 2.0 * float(dist.max()) + within_m)
            err = dist[ok] - hits.s
            out[name].append(err[np.abs(err) <= within_m])
    return {name: np.concatenate(e) if e else np.zeros(0) for name, e in out.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", type=Path)
    ap.add_argument("--env", required=True, choices=("bridge", "waterfront", "harbor"))
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--realism", choices=("field", "ideal"), default="field")
    ap.add_argument("--every-s", type=float, default=3.0, help="sample one ping per AUV at least this many seconds apart")
    ap.add_argument("--near-m", type=float, default=1.0, help="a contact this close to a structure lies on it")
    ap.add_argument("--config", type=Path, action="append", default=[], help="a config whose auv.cfar is one setting")
    ap.add_argument(
        "--seabed-strength",
        type=float,
        action="append",
        default=[],
        help="also render the sampled pings again at their true poses with this seabed backscatter",
    )
    args = ap.parse_args(argv)
    pings = sample_pings(args.mission, args.every_s)
    world = build_world(args.env, args.seed, args.realism == "field")
    print(f"printed on: {machine()}")
    print(f"{args.mission.name}: {len(pings)} pings sampled, contact on a structure = within {args.near_m} m of it")
    print(
        "| pings | CFAR setting | contacts per ping (mean / p90) | kbit per ping | on a structure, per ping | on structure | on clutter | elsewhere |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    settings = [("default", CfarConfig())] + [(c.name, load_config(c).auv.cfar) for c in args.config]
    sets = [("as recorded", pings)] + [(f"seabed {s:g}", rerendered(pings, world, s)) for s in args.seabed_strength]
    for label, sampled in sets:
        for name, cfg in settings:
            m = makeup(sampled, world, cfg, args.near_m)
            print(
                f"| {label} | {name} | {m.contacts_mean:.0f} / {m.contacts_p90:.0f} | {m.kbit_mean:.2f} | {m.structure_mean:.0f} | "
                f"{m.on_structure:.0%} | {m.on_clutter:.0%} | {m.elsewhere:.0%} |"
            )

    print()
    print(f"where contacts land (m behind the structure a level ray meets; those within {args.near_m} m of it):")
    print("| placement | contacts | median | mean | p10 | p90 |")
    print("| --- | --- | --- | --- | --- | --- |")
    placements = {name: SubmapConfig(sonar_elevation=name) for name in ("leading_edge", "centre")}
    for placement, e in placement_errors(pings, world, CfarConfig(), placements, args.near_m).items():
        print(
            f"| {placement} | {len(e)} | {np.median(e):+.3f} | {e.mean():+.3f} | {np.percentile(e, 10):+.3f} | "
            f"{np.percentile(e, 90):+.3f} |"
        )


if __name__ == "__main__":
    main()
