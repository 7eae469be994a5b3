"""Object sets, as plain shape descriptions (no PyBullet here).

Every object has a flat top face, sits flat on the table, and is described by parts in its own
frame (origin at the bottom centre of its bounding box, z up):

- ``"box"`` parts: ``half_extents`` (x, y, z) and an ``offset`` of the part centre;
- ``"cylinder"`` parts: ``radius``, ``height`` and ``offset``;
- ``"prism"`` parts: a convex polygon ``vertices`` (x, y) extruded to ``height``.

Sets, selected by name:

- ``"cubes"``: ``num_objects`` cubes of side ``size`` (default 0.05 m, the paper's sim cubes;
  the real ones are 0.065 m);
- ``"cylinders"``: radius 2.0-3.0 cm, height 3-6 cm;
- ``"novel"``: irregular shapes of different heights, generated: random convex prisms
  (5-8 sides), L-shapes, two-level stepped blocks and hexagonal prisms, 2.5-7 cm high;
- ``"mixed"``: cubes, cylinders and novel shapes in turn (training on varied shapes);
- ``"unseen"``: crosses and T-shapes (two welded boxes, 2.5-7 cm high), a family that no other
  set, ``"mixed"`` included, contains: the test of generalization to shapes never trained on;
- compositions ``"a+b+..."`` of sets and single shape kinds, taken in turn
  (:func:`parse_object_set`): ``"cubes+cylinders+l_shape+stepped"`` trains on as many
  L-shapes and stepped blocks as cubes.

``footprint_scale`` (every set but cubes) enlarges the flat tops without changing the
heights: cross-sections (radii, arm and step widths) by ``s``, lengths along an L's arm or a
block's long side by ``sqrt(s)``. The sim's sets use 1; the simulated real cell uses
:data:`REAL_CELL_FOOTPRINT_SCALE` so that every top has room for a real 13 mm-rim cup
(:func:`top_inradius` is at least 18 mm: 5 mm or more of play around the rim).

``porous_fraction`` makes that share of a scene's objects **porous** (foam, open-cell
sponge): a cup on its top rests flat but air leaks through, so it never seals
(:class:`~csar_torchrl.envs.sim.suction.SealCheck`). Porous objects are pale
(saturation 0.05-0.3, value 0.8-1.0), every other object is saturated (0.6-1.0): the material
is visible in the colour heightmap and nowhere in the depth one, the case where a policy that
reads colour can beat one that reads depth alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

__all__ = ["MAX_OBJECT_HEIGHT", "ObjectPart", "ObjectSpec", "OBJECT_SETS", "SHAPE_KINDS",
           "REAL_CELL_FOOTPRINT_SCALE", "make_object_specs", "max_footprint_radius",
           "parse_object_set", "TopFaces", "top_centres", "top_faces", "top_inradius"]

OBJECT_SETS = ("cubes", "cylinders", "novel", "mixed", "unseen")
#: Footprint scale of the simulated real cell's cylinders and novel shapes (see module doc).
REAL_CELL_FOOTPRINT_SCALE = 1.5
#: the tallest object any set makes (novel shapes: 2.5-7 cm; cylinders: 3-6 cm), in metres
MAX_OBJECT_HEIGHT = 0.07


@dataclass(frozen=True)
class ObjectPart:
    kind: str  # "box" | "cylinder" | "prism"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_extents: tuple[float, float, float] | None = None
    radius: float | None = None
    height: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """One object: its parts, colour, mass and footprint radius (for non-overlapping layout)."""

    name: str
    parts: tuple[ObjectPart, ...]
    height: float
    footprint_radius: float
    color: tuple[float, float, float, float]
    mass: float = 0.1
    meta: dict = field(default_factory=dict, compare=False)
    porous: bool = False  # air leaks through its top: a cup never seals on it


def _color(rng: np.random.Generator, *, porous: bool = False,
           ) -> tuple[float, float, float, float]:
    # Saturated random colours, kept away from the grey table; porous ones pale (module doc).
    hue = rng.uniform(0.0, 1.0)
    sat = rng.uniform(0.05, 0.3) if porous else rng.uniform(0.6, 1.0)
    val = rng.uniform(0.8, 1.0) if porous else rng.uniform(0.6, 1.0)
    i = int(hue * 6) % 6
    f = hue * 6 - int(hue * 6)
    p_, q_, t_ = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    rgb = [(val, t_, p_), (q_, val, p_), (p_, val, t_), (p_, q_, val), (t_, p_, val),
           (val, p_, q_)][i]
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)


def _cube(rng, size: float, k: int) -> ObjectSpec:
    h = size / 2.0
    part = ObjectPart("box", (0.0, 0.0, h), half_extents=(h, h, h))
    return ObjectSpec(f"cube_{k}", (part,), size, h * math.sqrt(2.0), _color(rng),
                      mass=0.1 * (size / 0.05) ** 3)


def _cylinder(rng, k: int, scale: float = 1.0) -> ObjectSpec:
    r = float(rng.uniform(0.02, 0.03)) * scale
    height = float(rng.uniform(0.03, 0.06))
    part = ObjectPart("cylinder", (0.0, 0.0, height / 2), radius=r, height=height)
    return ObjectSpec(f"cylinder_{k}", (part,), height, r, _color(rng), mass=0.08)


def _convex_polygon(rng, n: int, r_min: float, r_max: float) -> tuple[tuple[float, float], ...]:
    # Keep the polygon reasonably round: spread angles with jitter around a regular polygon.
    base = np.linspace(0, 2 * math.pi, n, endpoint=False)
    angles = base + rng.uniform(-0.25, 0.25, n) * (2 * math.pi / n)
    radii = rng.uniform(r_min, r_max, n)
    pts = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    # Convex hull (monotone chain) so the prism is convex whatever the radii.
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for pt in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], pt) <= 0:
            lower.pop()
        lower.append(tuple(pt))
    for pt in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], pt) <= 0:
            upper.pop()
        upper.append(tuple(pt))
    hull = lower[:-1] + upper[:-1]
    return tuple((float(x), float(y)) for x, y in hull)


NOVEL_KINDS = ("prism", "l_shape", "stepped", "hexagon")
UNSEEN_KINDS = ("cross", "t_shape")
#: members of an object-set composition (``"cubes+stepped"``): sets and single shape kinds
SHAPE_KINDS = ("cube", "cylinder", *NOVEL_KINDS, *UNSEEN_KINDS)


def _novel(rng, k: int, scale: float = 1.0, kind: str | None = None) -> ObjectSpec:
    kind = kind or NOVEL_KINDS[k % 4]
    height = float(rng.uniform(0.025, MAX_OBJECT_HEIGHT))
    long = math.sqrt(scale)  # lengths grow less than widths: the L stays an L
    if kind == "prism":
        verts = _convex_polygon(rng, int(rng.integers(5, 9)), 0.022 * scale, 0.035 * scale)
        part = ObjectPart("prism", (0.0, 0.0, 0.0), height=height, vertices=verts)
        radius = max(math.hypot(x, y) for x, y in verts)
        parts = (part,)
    elif kind == "hexagon":
        r = float(rng.uniform(0.022, 0.032)) * scale
        verts = tuple((r * math.cos(a), r * math.sin(a))
                      for a in np.linspace(0, 2 * math.pi, 6, endpoint=False))
        parts = (ObjectPart("prism", (0.0, 0.0, 0.0), height=height, vertices=verts),)
        radius = r
    elif kind == "l_shape":
        a = float(rng.uniform(0.05, 0.07)) * long  # long arm
        w = float(rng.uniform(0.025, 0.032)) * scale  # arm width
        hz = height / 2
        # arm1 runs along y on the -x side; arm2 runs along +x from its -y end.
        arm1 = ObjectPart("box", (-(a - w) / 2, 0.0, hz), half_extents=(w / 2, a / 2, hz))
        arm2 = ObjectPart("box", (w / 2, -(a - w) / 2, hz), half_extents=((a - w) / 2, w / 2, hz))
        parts = (arm1, arm2)
        radius = a / math.sqrt(2.0)
    else:  # stepped: a low wide block with a taller block on one half
        lx = float(rng.uniform(0.05, 0.065)) * scale  # two steps of lx / 2 each
        ly = float(rng.uniform(0.035, 0.045)) * long
        low = float(rng.uniform(0.02, 0.035))
        height = max(height, low + 0.015)
        base = ObjectPart("box", (lx / 4, 0.0, low / 2), half_extents=(lx / 4, ly / 2, low / 2))
        tall = ObjectPart("box", (-lx / 4, 0.0, height / 2),
                          half_extents=(lx / 4, ly / 2, height / 2))
        parts = (base, tall)
        radius = math.hypot(lx / 2, ly / 2)
    return ObjectSpec(f"{kind}_{k}", parts, height, radius, _color(rng), mass=0.08,
                      meta={"kind": kind})


def _unseen(rng, k: int, scale: float = 1.0, kind: str | None = None) -> ObjectSpec:
    kind = kind or UNSEEN_KINDS[k % 2]
    height = float(rng.uniform(0.025, MAX_OBJECT_HEIGHT))
    long = math.sqrt(scale)
    # arm / bar length; a T's corners are a / sqrt(2) out, so its bar stays shorter (10 fit
    # the sim's workspace)
    a = float(rng.uniform(0.055, 0.07) if kind == "cross" else rng.uniform(0.05, 0.06)) * long
    w = float(rng.uniform(0.025, 0.032)) * scale  # arm width
    hz = height / 2
    if kind == "cross":  # two arms crossing at the centre
        parts = (ObjectPart("box", (0.0, 0.0, hz), half_extents=(a / 2, w / 2, hz)),
                 ObjectPart("box", (0.0, 0.0, hz), half_extents=(w / 2, a / 2, hz)))
        radius = math.hypot(a / 2, w / 2)
    else:  # a bar along x at +y, and a stem down its middle
        parts = (ObjectPart("box", (0.0, (a - w) / 2, hz), half_extents=(a / 2, w / 2, hz)),
                 ObjectPart("box", (0.0, -w / 2, hz), half_extents=(w / 2, (a - w) / 2, hz)))
        radius = a / math.sqrt(2.0)
    return ObjectSpec(f"{kind}_{k}", parts, height, radius, _color(rng), mass=0.08,
                      meta={"kind": kind})


def make_object_specs(
    object_set: str, num_objects: int, rng: np.random.Generator, *, size: float = 0.05,
    footprint_scale: float = 1.0, porous_fraction: float = 0.0,
) -> list[ObjectSpec]:
    """``num_objects`` shapes of ``object_set`` (``"cubes"``, ``"cylinders"``, ``"novel"``,
    ``"mixed"``, ``"unseen"``).

    ``footprint_scale`` enlarges the tops of every shape but cubes (module doc); the
    random draws do not depend on it, so a seed gives the same scene at every scale.
    ``porous_fraction`` (in ``[0, 1)``) makes ``round(porous_fraction * num_objects)`` of the
    objects porous (at least one when it is > 0, never all): pale, and no cup seals on them.
    They are drawn after the shapes, so a seed gives the same shapes at every fraction; 0
    draws nothing more.

    Examples:
        >>> specs = make_object_specs("novel", 4, np.random.default_rng(0))
        >>> sorted({s.meta["kind"] for s in specs})
        ['hexagon', 'l_shape', 'prism', 'stepped']
        >>> [s.name for s in make_object_specs("mixed", 4, np.random.default_rng(0))]
        ['cube_0', 'cylinder_1', 'prism_0', 'cube_3']
        >>> [s.name for s in make_object_specs("unseen", 3, np.random.default_rng(0))]
        ['cross_0', 't_shape_1', 'cross_2']
        >>> specs = make_object_specs("cubes", 10, np.random.default_rng(0), porous_fraction=0.3)
        >>> sum(s.porous for s in specs)
        3
    """
    members = parse_object_set(object_set)
    if num_objects < 1:
        raise ValueError(f"num_objects must be >= 1, got {num_objects}.")
    if not 0.5 <= footprint_scale <= 3.0:
        raise ValueError(f"footprint_scale must be in [0.5, 3], got {footprint_scale}; 1 is the "
                         f"sim's sets, {REAL_CELL_FOOTPRINT_SCALE} the simulated real cell's.")
    porous_fraction = float(porous_fraction)
    if not 0.0 <= porous_fraction < 1.0:  # NaN fails too
        raise ValueError(f"porous_fraction must be in [0, 1), got {porous_fraction}: the share "
                         "of a scene's objects no cup seals on (0: none; some must seal).")
    num_porous = 0
    if porous_fraction > 0:
        if num_objects < 2:
            raise ValueError(f"porous_fraction={porous_fraction} with num_objects={num_objects}: "
                             "a scene needs an object that seals besides a porous one; use "
                             "num_objects >= 2.")
        num_porous = min(max(round(porous_fraction * num_objects), 1), num_objects - 1)
    if {"cubes", "cube"} & set(members):
        if not 0.01 <= size <= 0.15:
            raise ValueError(
                f"Cube size {size} m is outside [0.01, 0.15] m; the paper uses 0.05 (sim) and "
                "0.065 (real)."
            )
    specs, drawn = [], {"novel": 0, "unseen": 0}  # objects of each set member so far
    for k in range(num_objects):
        m = members[k % len(members)]
        if m in ("cubes", "cube"):
            specs.append(_cube(rng, size, k))
        elif m in ("cylinders", "cylinder"):
            specs.append(_cylinder(rng, k, footprint_scale))
        elif m in ("novel", "unseen"):
            make = _novel if m == "novel" else _unseen
            specs.append(make(rng, drawn[m], footprint_scale))
            drawn[m] += 1
        else:  # a single kind; named by the object's index (names stay unique)
            make = _novel if m in NOVEL_KINDS else _unseen
            specs.append(make(rng, k, footprint_scale, kind=m))
    if num_porous:
        for k in sorted(rng.choice(num_objects, size=num_porous, replace=False)):
            specs[k] = replace(specs[k], porous=True, color=_color(rng, porous=True))
    return specs


def parse_object_set(object_set: str) -> tuple[str, ...]:
    """The members of ``object_set``, in the order objects take them.

    A set name (``"cubes"``, ``"cylinders"``, ``"novel"``, ``"unseen"``) is itself;
    ``"mixed"`` is ``("cubes", "cylinders", "novel")``; a composition ``"a+b+..."`` joins sets
    and single shape kinds (:data:`SHAPE_KINDS`), e.g. ``"cubes+cylinders+l_shape+stepped"``
    weights L-shapes and stepped blocks as much as cubes. Object ``k`` is of member
    ``k % len(members)``; a ``"novel"`` member cycles through its four kinds.

    Examples:
        >>> parse_object_set("mixed")
        ('cubes', 'cylinders', 'novel')
        >>> parse_object_set("cubes+stepped")
        ('cubes', 'stepped')
    """
    if not isinstance(object_set, str):
        raise ValueError(f"object_set must be a string, got {object_set!r}.")
    members = ("cubes", "cylinders", "novel") if object_set == "mixed" else tuple(
        object_set.split("+"))
    allowed = ("cubes", "cylinders", "novel", "unseen", *SHAPE_KINDS)
    bad = [m for m in members if m not in allowed]
    if bad:
        raise ValueError(
            f"Unknown object set {object_set!r}: {', '.join(repr(b) for b in bad)} is not a set "
            f"({', '.join(OBJECT_SETS)}) or a shape kind ({', '.join(SHAPE_KINDS)}); join "
            "several with '+', e.g. 'cubes+cylinders+stepped'."
        )
    return members


def max_footprint_radius(object_set: str, *, size: float = 0.05,
                         footprint_scale: float = 1.0) -> float:
    """The largest footprint radius any draw of ``object_set`` can have (bin and put-down
    clearances that hold for every seed).

    Examples:
        >>> round(max_footprint_radius("cylinders", footprint_scale=1.5), 3)
        0.045
    """
    members = parse_object_set(object_set)
    if len(members) > 1 or members[0] in SHAPE_KINDS:
        return max(max_footprint_radius(_SET_OF.get(m, m), size=size,
                                        footprint_scale=footprint_scale) for m in members)
    s, long = float(footprint_scale), math.sqrt(float(footprint_scale))
    if object_set == "cubes":
        return size / math.sqrt(2.0)
    if object_set == "cylinders":
        return 0.03 * s
    if object_set == "unseen":
        return max(math.hypot(0.035 * long, 0.016 * s), 0.06 * long / math.sqrt(2.0))
    return max(0.035 * s, 0.032 * s, 0.07 * long / math.sqrt(2.0),
               math.hypot(0.065 * s / 2, 0.045 * long / 2))


_SET_OF = {"cube": "cubes", "cylinder": "cylinders", **{k: "novel" for k in NOVEL_KINDS},
           **{k: "unseen" for k in UNSEEN_KINDS}}


@dataclass(frozen=True)
class TopFaces:
    """An object's flat top faces, rasterised in its own frame (:func:`top_faces`).

    Attributes:
        xs: ``[n]`` cell centres along x and along y (object frame, metres).
        heights: ``[K]`` each face's height above the object's bottom (metres).
        masks: bool ``[K, n, n]`` (rows y, columns x): the visible part of each face (a higher
            face hides what lies under it).
        edge_distances: ``[K, n, n]`` distance (metres) from each cell of a face to that face's
            edge; 0 off the face.
        resolution: the cell size (metres).
    """

    xs: np.ndarray
    heights: np.ndarray
    masks: np.ndarray
    edge_distances: np.ndarray
    resolution: float

    def edge_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (metres) from each ``(x, y)`` point (object frame, ``[N, 2]``) to the edge of
        the top face under it: the radius of the largest disc centred there that stays on
        that face. 0 where no face lies under the point."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        n, res = len(self.xs), self.resolution
        j = np.floor((pts[:, 0] - self.xs[0]) / res + 0.5).astype(np.int64)
        i = np.floor((pts[:, 1] - self.xs[0]) / res + 0.5).astype(np.int64)
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        out = np.zeros(len(pts))
        if inside.any():
            out[inside] = self.edge_distances[:, i[inside], j[inside]].max(axis=0)
        return out

    def centres(self) -> np.ndarray:
        """``[K, 2]`` (x, y), object frame: each face's distance-transform maximum (the mean of
        the tied cells), the centre of the largest disc that fits on it."""
        out = []
        for dist in self.edge_distances:
            i, j = np.nonzero(dist >= dist.max() - 0.5 * self.resolution)  # the tied cells
            out.append((float(self.xs[j].mean()), float(self.xs[i].mean())))
        return np.asarray(out, dtype=np.float64)


def top_faces(spec: ObjectSpec, *, resolution: float = 0.0005) -> TopFaces:
    """Each flat top face of ``spec`` rasterised at ``resolution`` (parts of equal top height
    form one face), with the distance from every cell to its face's edge.

    Examples:
        >>> cube = make_object_specs("cubes", 1, np.random.default_rng(0), size=0.05)[0]
        >>> faces = top_faces(cube)
        >>> [round(float(d), 3) for d in faces.edge_distance(np.array([[0.0, 0.0], [0.02, 0.0]]))]
        [0.025, 0.005]
    """
    r = spec.footprint_radius + 2 * resolution
    n = int(math.ceil(2 * r / resolution))
    xs = (np.arange(n) + 0.5) * resolution - r
    gx, gy = np.meshgrid(xs, xs)
    tops: dict[float, np.ndarray] = {}
    for part in spec.parts:
        ox, oy, oz = part.offset
        if part.kind == "box":
            hx, hy, hz = part.half_extents
            inside = (np.abs(gx - ox) <= hx) & (np.abs(gy - oy) <= hy)
            z = oz + hz
        elif part.kind == "cylinder":
            inside = np.hypot(gx - ox, gy - oy) <= part.radius
            z = oz + part.height / 2
        else:
            v = np.asarray(part.vertices)
            inside = np.ones_like(gx, dtype=bool)
            for a, b in zip(v, np.roll(v, -1, axis=0), strict=True):  # convex, counter-clockwise
                inside &= (b[0] - a[0]) * (gy - oy - a[1]) - (b[1] - a[1]) * (gx - ox - a[0]) >= 0
            z = oz + part.height
        key = round(float(z), 6)
        tops[key] = tops.get(key, np.zeros_like(inside)) | inside
    heights = np.asarray(sorted(tops, reverse=True))
    masks, covered = [], np.zeros((n, n), dtype=bool)
    for z in heights:  # highest first: a face is what no higher one covers
        masks.append(tops[float(z)] & ~covered)
        covered |= tops[float(z)]
    # a cell's transform value is the distance to the nearest cell centre off the face, half a
    # cell beyond the edge
    dists = np.stack([np.where(m, (_face_distances(m) - 0.5) * resolution, 0.0) for m in masks])
    return TopFaces(xs, heights, np.stack(masks), dists, float(resolution))


def _face_distances(mask: np.ndarray) -> np.ndarray:
    dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2,
                                 cv2.DIST_MASK_PRECISE)
    return dist[1:-1, 1:-1]


def top_inradius(spec: ObjectSpec, *, resolution: float = 0.0005) -> float:
    """Radius (metres) of the largest disc that fits on one flat top face of ``spec``.

    Rasterises each part's top (at ``resolution``) and groups parts of equal height into one
    face; a cup seals only if its rim radius is smaller than this.

    Examples:
        >>> cube = make_object_specs("cubes", 1, np.random.default_rng(0), size=0.05)[0]
        >>> round(top_inradius(cube), 3)
        0.025
    """
    return float(top_faces(spec, resolution=resolution).edge_distances.max())


def top_centres(spec: ObjectSpec, *, resolution: float = 0.0005) -> np.ndarray:
    """The centre of each flat top face of ``spec``: ``[K, 2]`` (x, y) in the object frame.

    A face's centre is the centre of the largest disc that fits on it (its distance-transform
    maximum; the mean of the tied cells). For a cube or a cylinder it is the middle of the top;
    for a stepped block there is one per step, and for an L-shape it lies on the L, where the
    centre of the bounding box would not (the graded sim reward measures its distance to these
    points: :class:`~csar_torchrl.envs.sim.backend.PyBulletBackend`).

    Examples:
        >>> cube = make_object_specs("cubes", 1, np.random.default_rng(0), size=0.05)[0]
        >>> bool(np.abs(top_centres(cube)).max() < 1e-3)
        True
        >>> stepped = [s for s in make_object_specs("novel", 4, np.random.default_rng(0))
        ...            if s.meta["kind"] == "stepped"][0]
        >>> len(top_centres(stepped))   # one per step
        2
    """
    return top_faces(spec, resolution=resolution).centres()
