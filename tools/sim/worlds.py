"""The three environments of the paper, built deterministically from a seed.

- ``bridge``: a channel between seawalls, crossed by two bridges on large pylons (round and box).
- ``waterfront``: a shore seawall, three piers (decks on small pilings) and a footbridge on small pilings.
- ``harbor``: a quay, two solid piers, floating docks on pilings, mooring dolphins and three moored ships.

Each has land with buildings behind its seawalls (seen only by the LiDAR), a few moving boats, and designed
closed routes for the USV and the AUVs (corners as waypoints; :mod:`tools.sim.trajectory` rounds them).

:func:`field_world` turns such a world into one that differs across the waterline: seawalls become sloped
riprap or vertical steel sheet pile, hulls and boats taper to a smaller underwater section with a 1-4 m
draft, floating docks float on shallow pontoons, pilings carry growth below the water, fenders, ladders
and railings exist above the water only, and the seabed slopes and carries rocks, debris and tyres.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from protocol.errors import ConfigError
from tools.sim.world import Circle, Footprint, Lane, Polygon, Prism, World

ENVIRONMENTS = ("bridge", "waterfront", "harbor")
# materials: (LiDAR reflectivity 0-255, sonar strength)
CONCRETE, WOOD, STEEL, PLASTIC, FIBREGLASS = (70.0, 1.0), (40.0, 0.8), (95.0, 1.2), (55.0, 0.5), (120.0, 0.7)
ROCK, RUBBER = (60.0, 1.4), (10.0, 0.9)
_BURIED_M = 3.0  # structures that stand on the seabed reach this far below the mean depth (a sloped seabed)


def box(cx: float, cy: float, length: float, width: float, angle: float = 0.0) -> Polygon:
    """Rectangle centred at (cx, cy), `length` along `angle` (rad)."""
    c, s = math.cos(angle), math.sin(angle)
    pts = [(-length / 2, -width / 2), (length / 2, -width / 2), (length / 2, width / 2), (-length / 2, width / 2)]
    return Polygon(tuple((cx + c * x - s * y, cy + s * x + c * y) for x, y in pts))


def rect(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    return Polygon(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def hull(cx: float, cy: float, length: float, beam: float, heading: float) -> Polygon:
    """Convex ship hull footprint: a pointed bow at +length/2 along heading, a square stern."""
    c, s = math.cos(heading), math.sin(heading)
    half_l, half_b = length / 2, beam / 2
    pts = [(-half_l, -half_b), (0.6 * half_l, -half_b), (half_l, 0.0), (0.6 * half_l, half_b), (-half_l, half_b)]
    return Polygon(tuple((cx + c * x - s * y, cy + s * x + c * y) for x, y in pts))


def _prism(kind: str, fp: Circle | Polygon, zb: float, zt: float, mat: tuple[float, float], **kw: object) -> Prism:
    return Prism(kind, fp, zb, zt, reflectivity=mat[0], sonar_strength=mat[1], **kw)


def _shore(
    rng: np.random.Generator,
    depth: float,
    y_wall: float,
    x0: float,
    x1: float,
    north: bool,
    n_buildings: int,
    setback: tuple[float, float],
) -> list[Prism]:
    """A straight seawall (1 m thick, seabed to +2 m) and buildings on the land behind it."""
    sgn = 1.0 if north else -1.0
    wall = rect(x0, min(y_wall, y_wall + sgn), x1, max(y_wall, y_wall + sgn))
    # the ground behind the wall is flush with its top: below the LiDAR (~1.8 m) and hidden by the wall from
    # the water, so only the wall and the buildings on the land are modelled
    out = [_prism("seawall", wall, -depth, 2.0, CONCRETE)]
    xs = np.linspace(x0 + 12, x1 - 12, n_buildings) + rng.uniform(-4, 4, n_buildings)
    for x in xs:
        length, width = rng.uniform(8, 20), rng.uniform(8, 15)
        y = y_wall + sgn * (rng.uniform(*setback) + width / 2)
        out.append(
            _prism(
                "building",
                box(float(x), float(y), length, width, rng.uniform(-0.2, 0.2)),
                2.0,
                float(rng.uniform(6, 25)),
                (float(rng.uniform(40, 110)), 1.0),
            )
        )
    return out


def _pier_on_pilings(
    rng: np.random.Generator,
    depth: float,
    xc: float,
    y0: float,
    y1: float,
    width: float,
    deck_z: tuple[float, float],
    rows: int,
    spacing: float,
    kind: str = "deck",
) -> list[Prism]:
    """A deck on rows of small pilings; nothing but the pilings under water."""
    out = [_prism(kind, rect(xc - width / 2, y0, xc + width / 2, y1), deck_z[0], deck_z[1], WOOD)]
    xs = np.linspace(xc - width / 2 + 0.5, xc + width / 2 - 0.5, rows)
    ys = np.arange(y0 + 1.0, y1 - 0.5, spacing)
    for x in xs:
        for y in ys:
            out.append(
                _prism(
                    "piling",
                    Circle(float(x + rng.normal(0, 0.1)), float(y + rng.normal(0, 0.1)), float(rng.uniform(0.15, 0.3))),
                    -depth,
                    deck_z[0],
                    WOOD,
                )
            )
    return out


def _boat(
    rng: np.random.Generator, start: tuple[float, float], direction: tuple[float, float], length: float, speed: float
) -> Prism:
    d = np.asarray(direction, dtype=np.float64) / np.hypot(*direction)
    fp = hull(start[0], start[1], float(rng.uniform(6, 9)), float(rng.uniform(2.2, 3.0)), math.atan2(d[1], d[0]))
    return _prism(
        "boat", fp, -0.6, 1.2, FIBREGLASS, lane=Lane((float(d[0]), float(d[1])), length, speed, float(rng.uniform(0, 2)))
    )


def bridge(seed: int) -> World:
    rng = np.random.default_rng([seed, 1])
    depth = float(rng.uniform(7.0, 9.0))
    p: list[Prism] = []
    p += _shore(rng, depth, 45.0, -110, 110, True, 6, (5, 15))
    p += _shore(rng, depth, -45.0, -110, 110, False, 6, (5, 15))
    x1 = -35.0 + rng.uniform(-3, 3)
    for y in (-15.0, 15.0):
        p.append(_prism("pylon", Circle(x1, y + rng.uniform(-1, 1), float(rng.uniform(1.5, 2.0))), -depth, 7.0, CONCRETE))
    p.append(_prism("deck", rect(x1 - 5, -47, x1 + 5, 47), 7.0, 8.5, CONCRETE))
    x2 = 45.0 + rng.uniform(-3, 3)
    for y in (-22.0, 0.0, 22.0):
        p.append(_prism("pylon", box(x2, y, 2.5, 4.0), -depth, 6.0, CONCRETE))
    p.append(_prism("deck", rect(x2 - 4, -47, x2 + 4, 47), 6.0, 7.2, CONCRETE))
    p.append(_boat(rng, (-100.0, -8.0), (1.0, 0.0), 200.0, float(rng.uniform(2, 3))))
    p.append(_boat(rng, (100.0, 8.0), (-1.0, 0.0), 200.0, float(rng.uniform(1.5, 2.5))))
    usv = ((-95.0, -32.0), (95.0, -32.0), (95.0, 32.0), (-95.0, 32.0))
    auvs = (
        ((-70.0, -33.0), (-70.0, 0.0), (10.0, 0.0), (10.0, -33.0)),
        ((90.0, 30.0), (10.0, 30.0), (10.0, 8.0), (90.0, 8.0)),
        ((-85.0, 5.0), (-85.0, 33.0), (-10.0, 33.0), (-10.0, 5.0)),
    )
    return World("bridge", seed, depth, tuple(p), (-110.0, -85.0, 110.0, 85.0), usv, auvs)


def waterfront(seed: int) -> World:
    rng = np.random.default_rng([seed, 2])
    depth = float(rng.uniform(5.5, 7.0))
    p: list[Prism] = []
    p += _shore(rng, depth, 50.0, -110, 110, True, 7, (4, 14))
    for xc in (-50.0, 0.0, 50.0):
        p += _pier_on_pilings(
            rng, depth, xc + rng.uniform(-2, 2), 5.0 + rng.uniform(-3, 3), 50.0, 8.0, (1.8, 2.4), 3, float(rng.uniform(4.0, 5.0))
        )
    p += _pier_on_pilings(rng, depth, -90.0, -10.0, 50.0, 2.5, (1.5, 2.0), 2, 6.0, kind="footbridge")
    p.append(_boat(rng, (-100.0, -38.0), (1.0, 0.0), 200.0, float(rng.uniform(2, 3))))
    p.append(_boat(rng, (100.0, -48.0), (-1.0, 0.0), 200.0, float(rng.uniform(1.5, 2.5))))
    usv = (
        (-76.0, -20.0),
        (-76.0, 38.0),
        (-65.0, 38.0),
        (-65.0, -5.0),
        (-31.0, -5.0),
        (-31.0, 38.0),
        (-19.0, 38.0),
        (-19.0, -5.0),
        (19.0, -5.0),
        (19.0, 38.0),
        (31.0, 38.0),
        (31.0, -5.0),
        (69.0, -5.0),
        (69.0, 38.0),
        (81.0, 38.0),
        (81.0, -20.0),
    )
    auvs = (
        (
            (-74.0, -12.0),
            (-74.0, 40.0),
            (-66.0, 40.0),
            (-66.0, -2.0),
            (-29.0, -2.0),
            (-29.0, 40.0),
            (-21.0, 40.0),
            (-21.0, -12.0),
        ),
        ((79.0, -12.0), (79.0, 40.0), (71.0, 40.0), (71.0, -2.0), (29.0, -2.0), (29.0, 40.0), (21.0, 40.0), (21.0, -12.0)),
        ((-72.0, -12.0), (75.0, -12.0), (75.0, -3.0), (-72.0, -3.0)),
    )
    return World("waterfront", seed, depth, tuple(p), (-110.0, -60.0, 110.0, 90.0), usv, auvs)


def harbor(seed: int) -> World:
    rng = np.random.default_rng([seed, 3])
    depth = float(rng.uniform(9.0, 11.0))
    p: list[Prism] = []
    p += _shore(rng, depth, 60.0, -110, 110, True, 7, (5, 15))
    for x0 in (-50.0, 38.0):
        p.append(_prism("pier", rect(x0, -10.0, x0 + 12.0, 60.0), -depth, 2.0, CONCRETE))
    ships = ((-32.5, 25.0, 50.0, 10.0), (32.5, 17.5, 45.0, 10.0), (55.5, 25.0, 40.0, 9.0))
    for cx, cy, length, beam in ships:
        length, beam = length + rng.uniform(-4, 0), beam + rng.uniform(-1, 0)
        draft, freeboard = float(rng.uniform(3, 5)), float(rng.uniform(3, 5))
        heading = math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2
        p.append(_prism("hull", hull(cx, cy, length, beam, heading), -draft, freeboard, STEEL, steel=True))
        stern_y = cy - math.sin(heading) * length * 0.3
        p.append(
            _prism(
                "superstructure",
                box(cx, stern_y, length * 0.2, beam * 0.8, math.pi / 2),
                freeboard,
                freeboard + float(rng.uniform(5, 9)),
                STEEL,
                steel=True,
            )
        )
    for xd in (-95.0, -75.0):
        p.append(_prism("floating_dock", rect(xd - 1.5, 30.0, xd + 1.5, 59.5), -0.5, 0.4, PLASTIC))
        for y in (32.0, 45.0, 58.0):
            for dx in (-1.8, 1.8):
                p.append(_prism("piling", Circle(xd + dx, y, 0.25), -depth, 3.0, WOOD))
    for cx, cy in ((-35.0, -15.0), (-100.0, -20.0), (95.0, -15.0)):
        for k in range(3):
            a = 2 * math.pi * k / 3 + rng.uniform(0, 1)
            p.append(_prism("piling", Circle(cx + 0.9 * math.cos(a), cy + 0.9 * math.sin(a), 0.3), -depth, 3.0, WOOD))
    p.append(_boat(rng, (-100.0, -48.0), (1.0, 0.0), 200.0, float(rng.uniform(2, 3))))
    p.append(_boat(rng, (0.0, -40.0), (0.0, 1.0), 80.0, float(rng.uniform(1.0, 1.5))))
    usv = (
        (-12.0, -25.0),
        (-12.0, 45.0),
        (12.0, 45.0),
        (12.0, -20.0),
        (72.0, -20.0),
        (72.0, 45.0),
        (90.0, 45.0),
        (90.0, -35.0),
        (-85.0, -35.0),
        (-85.0, 15.0),
        (-62.0, 15.0),
        (-62.0, -25.0),
    )
    auvs = (
        ((-20.0, -15.0), (-20.0, 40.0), (20.0, 40.0), (20.0, -15.0)),
        ((66.0, 48.0), (66.0, -12.0), (82.0, -12.0), (82.0, 48.0)),
        ((-88.0, -25.0), (-88.0, 12.0), (-60.0, 12.0), (-60.0, -25.0)),
    )
    return World("harbor", seed, depth, tuple(p), (-110.0, -60.0, 110.0, 100.0), usv, auvs)


BUILDERS = {"bridge": bridge, "waterfront": waterfront, "harbor": harbor}


def shrink(fp: Footprint, factor: float) -> Footprint:
    """The footprint scaled by `factor` about its centre (centroid of a polygon's vertices)."""
    if isinstance(fp, Circle):
        return Circle(fp.cx, fp.cy, fp.r * factor)
    v = fp.array()
    c = v.mean(axis=0)
    return Polygon(tuple((float(x), float(y)) for x, y in c + (v - c) * factor))


def _grown(p: Prism, depth: float, rng: np.random.Generator) -> list[Prism]:
    """A piling or pylon: its section above the low-water mark, and a thicker one (marine growth) below."""
    assert isinstance(p.footprint, Circle)
    growth = float(rng.uniform(0.05, 0.15)) if p.kind == "piling" else float(rng.uniform(0.1, 0.3))
    f = p.footprint
    below = Circle(f.cx, f.cy, f.r + growth)
    return [
        replace(p, z_bottom=-0.3),
        replace(
            p, footprint=below, z_bottom=-depth - _BURIED_M, z_top=-0.3, reflectivity=30.0, sonar_strength=p.sonar_strength * 1.3
        ),
    ]


def _tapered(p: Prism, draft_m: float, waterline_m: float) -> list[Prism]:
    """A hull: its full footprint from just below the water up, then two narrower tiers down to the draft."""
    return [
        replace(p, z_bottom=-waterline_m),
        replace(p, footprint=shrink(p.footprint, 0.85), z_bottom=-0.55 * draft_m, z_top=-waterline_m),
        replace(p, footprint=shrink(p.footprint, 0.6), z_bottom=-draft_m, z_top=-0.55 * draft_m),
    ]


def _seawall(p: Prism, depth: float, rng: np.random.Generator) -> list[Prism]:
    """A straight seawall split into stretches of sloped riprap (stepped boulders down to the seabed,
    vertical wall above +1 m) and of steel sheet pile."""
    v = p.footprint.array()  # type: ignore[union-attr]
    x0, x1, y0, y1 = v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()
    toward_water = -1.0 if (y0 + y1) / 2 > 0 else 1.0
    face = y0 if toward_water < 0 else y1
    out: list[Prism] = []
    xs = [float(x0)]
    while xs[-1] < x1:
        xs.append(min(float(x1), xs[-1] + float(rng.uniform(35.0, 70.0))))
    for a, b in zip(xs[:-1], xs[1:], strict=False):
        if rng.uniform() < 0.5:
            out.append(
                replace(
                    p,
                    footprint=rect(a, y0, b, y1),
                    z_bottom=-depth - _BURIED_M,
                    reflectivity=STEEL[0],
                    sonar_strength=STEEL[1],
                    steel=True,
                    kind="sheet_pile",
                )
            )
            continue
        out.append(replace(p, footprint=rect(a, y0, b, y1), z_bottom=1.0))
        slope = math.radians(float(rng.uniform(35.0, 45.0)))
        tops = np.linspace(1.0, -depth, 7)[1:]  # step tops; each box reaches out to where the slope meets its top
        for z_top in tops:
            reach = (1.0 - z_top) / math.tan(slope)
            ya, yb = sorted((face, face + toward_water * reach))
            out.append(
                Prism(
                    "riprap",
                    rect(a, ya, b, yb),
                    -depth - _BURIED_M,
                    float(z_top),
                    reflectivity=ROCK[0],
                    sonar_strength=ROCK[1],
                    bottom=True,
                )
            )
    return out


def _above_water_fittings(p: Prism, rng: np.random.Generator) -> list[Prism]:
    """Fenders along a pier's or dock's long sides, a ladder at its southern (seaward) end, railings on a deck."""
    v = p.footprint.array()  # type: ignore[union-attr]
    x0, x1, y0, y1 = v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()
    out: list[Prism] = []
    for x_side, sgn in ((x0, -1.0), (x1, 1.0)):
        for y in np.arange(y0 + 3.0, y1 - 2.0, float(rng.uniform(6.0, 9.0))):
            out.append(_prism("fender", Circle(float(x_side + sgn * 0.3), float(y), 0.3), 0.2, max(p.z_top - 0.2, 0.6), RUBBER))
        if p.z_top - p.z_bottom < 3.0:  # a deck: railings along its edges
            out.append(
                _prism(
                    "railing",
                    rect(
                        float(x_side) - 0.05 if sgn < 0 else float(x_side) - 0.1,
                        y0 + 1.0,
                        float(x_side) + 0.1 if sgn < 0 else float(x_side) + 0.05,
                        y1 - 1.0,
                    ),
                    p.z_top,
                    p.z_top + 1.0,
                    STEEL,
                )
            )
    xl = float(rng.uniform(x0 + 1.0, x1 - 1.0))  # the ladder hangs from the southern (seaward) end
    out.append(_prism("ladder", rect(xl - 0.25, y0 - 0.15, xl + 0.25, y0), 0.0, p.z_top, STEEL))
    return out


def _floating_dock(p: Prism) -> list[Prism]:
    """A dock deck just above the water on rows of shallow pontoons."""
    v = p.footprint.array()  # type: ignore[union-attr]
    x0, x1, y0, y1 = v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()
    out = [replace(p, z_bottom=0.05)]
    xc = (x0 + x1) / 2
    for y in np.arange(y0 + 1.5, y1 - 0.5, 3.0):
        out.append(
            _prism(
                "pontoon", rect(xc - 0.4 * (x1 - x0), float(y) - 0.6, xc + 0.4 * (x1 - x0), float(y) + 0.6), -0.6, 0.05, PLASTIC
            )
        )
    return out


def _rock(rng: np.random.Generator, cx: float, cy: float, size: float) -> Polygon:
    """A convex rock footprint: a stretched, rotated hexagon."""
    a = np.linspace(0, 2 * math.pi, 6, endpoint=False)
    pts = np.column_stack([np.cos(a) * size, np.sin(a) * size * float(rng.uniform(0.5, 1.0))])
    r = float(rng.uniform(0, math.pi))
    rot = np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])
    return Polygon(tuple((float(cx + x), float(cy + y)) for x, y in pts @ rot.T))


def _clutter(world: World, rng: np.random.Generator, seabed_grad: tuple[float, float], n: int) -> list[Prism]:
    """Rocks, debris and tyres on the seabed near the robots' routes, clear of the structures."""
    routes = [np.asarray(r) for r in (world.usv_route, *world.auv_routes) if r]
    pts = np.concatenate(routes)
    out: list[Prism] = []
    for _ in range(4 * n):
        if len(out) == n:
            break
        a, b = pts[rng.integers(len(pts))], pts[rng.integers(len(pts))]
        xy = a + rng.uniform() * (b - a) + rng.normal(0.0, 8.0, 2)
        if world.horizontal_distance(xy[None], (-world.depth - _BURIED_M, 0.0))[0] < 1.5:
            continue
        z0 = float(-world.depth + xy[0] * seabed_grad[0] + xy[1] * seabed_grad[1])
        kind = str(rng.choice(["rock", "rock", "debris", "tyre"]))
        if kind == "rock":
            fp: Footprint = _rock(rng, float(xy[0]), float(xy[1]), float(rng.uniform(0.3, 1.0)))
            h, mat = float(rng.uniform(0.2, 0.8)), ROCK
        elif kind == "debris":
            fp, h, mat = (
                box(
                    float(xy[0]),
                    float(xy[1]),
                    float(rng.uniform(0.8, 2.5)),
                    float(rng.uniform(0.3, 1.0)),
                    float(rng.uniform(0, math.pi)),
                ),
                float(rng.uniform(0.2, 0.6)),
                STEEL,
            )
        else:
            fp, h, mat = Circle(float(xy[0]), float(xy[1]), 0.35), 0.25, RUBBER
        out.append(_prism(kind, fp, z0 - 0.5, z0 + h, mat, bottom=True))
    return out


def field_world(world: World, seed: int) -> World:
    """`world` with field geometry that differs above and below the water, and a sloped, cluttered seabed."""
    rng = np.random.default_rng([seed, 4, ENVIRONMENTS.index(world.name)])
    depth = world.depth
    out: list[Prism] = []
    for p in world.prisms:
        if p.kind == "seawall":
            out += _seawall(p, depth, rng)
        elif p.kind in ("piling", "pylon") and isinstance(p.footprint, Circle):
            out += _grown(p, depth, rng)
        elif p.kind == "pylon":
            out.append(replace(p, z_bottom=-depth - _BURIED_M))
        elif p.kind == "hull":
            out += _tapered(p, float(rng.uniform(1.0, 4.0)), 0.3)
            out += [
                _prism("fender", Circle(float(x), float(y), 0.4), 0.3, 1.5, RUBBER) for x, y in p.footprint.array()[[0, 1, -1]]
            ]  # type: ignore[union-attr]
        elif p.kind == "boat":
            out += _tapered(p, -p.z_bottom, 0.1)
        elif p.kind == "floating_dock":
            out += _floating_dock(p)
            out += _above_water_fittings(replace(p, z_top=0.4), rng)
        elif p.kind == "pier":
            out.append(replace(p, z_bottom=-depth - _BURIED_M))
            out += _above_water_fittings(p, rng)
        elif p.kind in ("deck", "footbridge") and p.z_top < 4.0:
            out.append(p)
            out += _above_water_fittings(p, rng)
        else:
            out.append(p)
    g = float(rng.uniform(0.003, 0.008))
    a = float(rng.uniform(0, 2 * math.pi))
    grad = (g * math.cos(a), g * math.sin(a))
    out += _clutter(world, rng, grad, 60)
    return replace(world, prisms=tuple(out), seabed_grad=grad)


def build_world(env: str, seed: int, field: bool) -> World:
    """The environment `env` (one of ENVIRONMENTS) for `seed`; `field`: with the field-realism geometry."""
    if env not in BUILDERS:
        raise ConfigError(f"unknown environment {env!r}; choose one of {', '.join(ENVIRONMENTS)}")
    world = BUILDERS[env](seed)
    return field_world(world, seed) if field else world
