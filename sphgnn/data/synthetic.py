"""Procedural indoor panoramas, rendered analytically by numpy ray casting (the embedded default
data).

A scene is a room (a union of axis-aligned boxes: a box, an L-shape or a box with alcoves), some
furniture (boxes and vertical cylinders standing on the floor), point lights and optional windows.
Surfaces carry textures whose scale is fixed in world units (planks, tiles, stripes, grain), so
texture density is a depth cue as in real rooms, and Lambertian shading from the lights.

World frame: metres, ``+Z`` up, the floor at ``Z = 0``. The camera frame is the one of
:mod:`sphgnn.sampling` (``x`` forward, ``y`` right, ``z`` down); the camera looks along world
``(cos yaw, sin yaw, 0)``. Depth is range (distance from the camera centre), 0 where invalid
(windows, simulated sensor dropout).

The same ``(seed, index)`` gives the same panorama: every random choice comes from
``numpy.random.default_rng([seed, index])``.
"""

from __future__ import annotations

import io
import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._checks import check_size
from .._io import atomic_write_bytes
from ..sampling import pixel_directions
from .datasets import PanoramaDataset

log = logging.getLogger(__name__)

_EPS = 1e-9


Vec3 = tuple[float, float, float]
"""A point (world metres, Z up) or an RGB colour in 0..1."""


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo <= p <= hi`` (world metres)."""

    lo: Vec3
    hi: Vec3
    color: Vec3 = (0.6, 0.6, 0.6)
    texture: str = "plain"  # plain | grain | stripes
    scale: float = 0.2  # texture period in metres


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder standing on the floor: centre ``(x, y)``, ``radius``, ``height``."""

    x: float
    y: float
    radius: float
    height: float
    color: Vec3 = (0.5, 0.4, 0.3)


@dataclass(frozen=True)
class Window:
    """An opening on a wall plane of the room: no depth (invalid) and bright outside light.

    ``axis`` 0 or 1 and ``value`` give the wall plane (``X = value`` or ``Y = value``); ``u`` is the
    range along the wall's horizontal axis and ``z`` the height range.
    """

    axis: int
    value: float
    u: tuple[float, float]
    z: tuple[float, float]


@dataclass(frozen=True)
class Light:
    """A point light at ``(x, y, z)`` of ``power`` (Lambertian, falling off as 1 / (4 + d^2))."""

    x: float
    y: float
    z: float
    power: float


@dataclass(frozen=True)
class Surface:
    """The look of the floor or of the walls: a ``texture`` of period ``scale`` metres times
    ``color``."""

    texture: str  # plain | tiles | planks | stripes | grain
    color: Vec3
    scale: float


@dataclass(frozen=True)
class Hole:
    """A disc of missing depth (a sensor dropout) at ``(u, v)`` of ``radius``, in 0..1 image units
    (``u`` wraps around)."""

    u: float
    v: float
    radius: float


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs. ``rooms[0]`` holds the camera; the others are attached to
    it."""

    rooms: tuple[Box, ...]
    camera: Vec3
    yaw: float = 0.0
    furniture: tuple[Box | Cylinder, ...] = ()
    lights: tuple[Light, ...] = (Light(0.0, 0.0, 2.5, 6.0),)
    windows: tuple[Window, ...] = ()
    floor: Surface = Surface("tiles", (0.55, 0.5, 0.45), 0.5)
    wall: Surface = Surface("plain", (0.8, 0.78, 0.72), 0.3)
    ceiling_color: Vec3 = (0.92, 0.92, 0.9)
    dropout: tuple[Hole, ...] = ()


# --------------------------------------------------------------------------- random scenes


def random_scene(rng: np.random.Generator) -> Scene:
    """A random furnished room: box, L-shaped or with alcoves; camera, yaw, lights, windows."""
    rooms, kind = _random_rooms(rng)
    sx, sy, height = rooms[0].hi
    cam = (rng.uniform(0.8, sx - 0.8), rng.uniform(0.8, sy - 0.8), rng.uniform(1.0, 1.7))
    furniture = _random_furniture(rng, rooms[0], cam)
    lights = tuple(
        Light(
            rng.uniform(0.5, sx - 0.5), rng.uniform(0.5, sy - 0.5), height - 0.2, rng.uniform(3, 10)
        )
        for _ in range(rng.integers(1, 3))
    )
    windows = _random_windows(rng, rooms[0], on_far_walls=kind != "L")
    floor = Surface(
        str(rng.choice(["tiles", "planks"])),
        tuple(rng.uniform(0.25, 0.7, 3)),
        rng.uniform(0.15, 0.6),
    )
    wall = Surface(
        str(rng.choice(["plain", "stripes"])),
        tuple(rng.uniform(0.55, 0.9, 3)),
        rng.uniform(0.1, 0.4),
    )
    dropout = tuple(
        Hole(rng.random(), rng.random(), rng.uniform(0.01, 0.04)) for _ in range(rng.integers(0, 3))
    )
    return Scene(
        rooms,
        cam,
        float(rng.uniform(-np.pi, np.pi)),
        furniture,
        lights,
        windows,
        floor,
        wall,
        tuple(rng.uniform(0.85, 0.97, 3)),
        dropout,
    )


def _random_rooms(rng: np.random.Generator) -> tuple[tuple[Box, ...], str]:
    """The main room ``(0, 0, 0) .. (sx, sy, height)`` and what is attached to it, and the kind
    (``"box"``, ``"L"`` or ``"alcoves"``)."""
    sx, sy = rng.uniform(3.0, 8.0, 2)
    height = rng.uniform(2.4, 3.4)
    rooms = [Box((0.0, 0.0, 0.0), (sx, sy, height))]
    kind = str(rng.choice(["box", "L", "alcoves"], p=[0.4, 0.3, 0.3]))
    if kind == "L":  # a second box sharing part of the wall X = sx
        ex, ey = rng.uniform(2.0, 5.0), rng.uniform(1.5, sy * 0.8)
        y0 = rng.uniform(0, sy - ey)
        rooms.append(Box((sx - 0.5, y0, 0.0), (sx + ex, y0 + ey, height)))
    elif kind == "alcoves":
        for wall in rng.permutation(4)[: rng.integers(1, 4)]:
            depth, span = rng.uniform(0.5, 1.2), rng.uniform(1.0, 2.5)
            top = height * rng.uniform(0.75, 1.0)
            if wall < 2:  # on a wall Y = 0 or Y = sy
                x0 = rng.uniform(0.3, max(0.31, sx - span - 0.3))
                y_lo, y_hi = (-depth, 0.1) if wall == 0 else (sy - 0.1, sy + depth)
                rooms.append(Box((x0, y_lo, 0.0), (x0 + span, y_hi, top)))
            else:  # on a wall X = 0 (the L extension, if any, is on X = sx)
                y0 = rng.uniform(0.3, max(0.31, sy - span - 0.3))
                rooms.append(Box((-depth, y0, 0.0), (0.1, y0 + span, top)))
    return tuple(rooms), kind


def _random_furniture(rng: np.random.Generator, room: Box, cam: Vec3) -> tuple[Box | Cylinder, ...]:
    """1 to 6 boxes (70%) and cylinders in ``room``, each kept at least 0.5 m from the camera
    (10 tries, else left out)."""
    sx, sy, height = room.hi
    furniture: list[Box | Cylinder] = []
    for _ in range(rng.integers(1, 7)):
        color = tuple(rng.uniform(0.15, 0.85, 3))
        for _attempt in range(10):
            if rng.random() < 0.7:
                w, d = rng.uniform(0.4, 2.0, 2)
                h = rng.uniform(0.4, min(2.0, height - 0.3))
                x0, y0 = rng.uniform(0.05, sx - w - 0.05), rng.uniform(0.05, sy - d - 0.05)
                far = not (x0 - 0.5 < cam[0] < x0 + w + 0.5 and y0 - 0.5 < cam[1] < y0 + d + 0.5)
                item: Box | Cylinder = Box(
                    (x0, y0, 0.0),
                    (x0 + w, y0 + d, h),
                    color,
                    str(rng.choice(["plain", "grain", "stripes"])),
                    rng.uniform(0.05, 0.3),
                )
            else:
                r, h = rng.uniform(0.1, 0.5), rng.uniform(0.4, height)
                x, y = rng.uniform(r + 0.05, sx - r - 0.05), rng.uniform(r + 0.05, sy - r - 0.05)
                far = np.hypot(x - cam[0], y - cam[1]) > r + 0.5
                item = Cylinder(x, y, r, h, color)
            if far:
                furniture.append(item)
                break
    return tuple(furniture)


def _random_windows(rng: np.random.Generator, room: Box, on_far_walls: bool) -> tuple[Window, ...]:
    """None (half the scenes) or 1 to 2 windows on the walls of ``room``: ``X = 0`` / ``Y = 0``,
    or with ``on_far_walls`` also ``X = sx`` / ``Y = sy``."""
    sx, sy, height = room.hi
    windows = []
    if rng.random() < 0.5:
        for _ in range(rng.integers(1, 3)):
            axis = int(rng.integers(0, 2))
            length = sy if axis == 0 else sx
            span = rng.uniform(0.6, min(2.0, length - 0.6))
            u0 = rng.uniform(0.3, length - span - 0.3)
            z0 = rng.uniform(0.7, 1.1)
            windows.append(
                Window(
                    axis,
                    0.0 if rng.random() < 0.5 or not on_far_walls else (sx, sy)[axis],
                    (u0, u0 + span),
                    (z0, min(height - 0.2, z0 + rng.uniform(0.8, 1.4))),
                )
            )
    return tuple(windows)


# --------------------------------------------------------------------------- ray casting


def _slabs(o: np.ndarray, d: np.ndarray, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis ray parameters of the two slab planes, ordered: (near [N, 3], far [N, 3])."""
    inv = 1.0 / np.where(np.abs(d) < _EPS, _EPS, d)
    t1 = (np.asarray(lo) - o) * inv
    t2 = (np.asarray(hi) - o) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _room_exit(
    o: np.ndarray, d: np.ndarray, rooms: tuple[Box, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where rays from inside ``rooms[0]`` leave the union of the rooms: t [N], axis [N],
    box index [N].

    A ray leaves the main box and, if it then stands inside an attached box, leaves that one (two
    convex boxes: it cannot come back into the first)."""
    _, far = _slabs(o, d, rooms[0].lo, rooms[0].hi)
    axis = far.argmin(1)
    t = far[np.arange(len(d)), axis]
    box = np.zeros(len(d), np.int64)
    p = o + (t + 1e-6)[:, None] * d
    for k, room in enumerate(rooms[1:], start=1):
        inside = np.all((p > np.asarray(room.lo)) & (p < np.asarray(room.hi)), axis=1)
        if inside.any():
            _, far_k = _slabs(o, d[inside], room.lo, room.hi)
            ax_k = far_k.argmin(1)
            t[inside] = far_k[np.arange(len(ax_k)), ax_k]
            axis[inside] = ax_k
            box[inside] = k
    return t, axis, box


def _hit_box(o, d, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance (inf when missed) and the entered face's axis, for a camera outside
    ``box``."""
    near, far = _slabs(o, d, box.lo, box.hi)
    axis = near.argmax(1)
    t_near = near[np.arange(len(d)), axis]
    hit = (t_near <= far.min(1)) & (t_near > 0)
    return np.where(hit, t_near, np.inf), axis


def _hit_cylinder(o, d, cyl: Cylinder) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance (inf when missed) and whether the top cap (True) or the side was hit."""
    ox, oy = o[0] - cyl.x, o[1] - cyl.y
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox**2 + oy**2 - cyl.radius**2
    disc = b * b - 4 * a * c
    root = np.sqrt(np.maximum(disc, 0))
    t_side = (-b - root) / np.maximum(2 * a, _EPS)
    z = o[2] + t_side * d[:, 2]
    side = (disc >= 0) & (t_side > 0) & (z >= 0) & (z <= cyl.height)
    t_cap = (cyl.height - o[2]) / np.where(np.abs(d[:, 2]) < _EPS, _EPS, d[:, 2])
    px, py = ox + t_cap * d[:, 0], oy + t_cap * d[:, 1]
    cap = (t_cap > 0) & (px**2 + py**2 <= cyl.radius**2)
    t = np.where(side, t_side, np.inf)
    use_cap = cap & (t_cap < t)
    return np.where(use_cap, t_cap, t), use_cap


# --------------------------------------------------------------------------- textures


def _hash(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic lattice noise in [0, 1) from integer coordinates."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF) / 65536.0


def _pattern(kind: str, u: np.ndarray, v: np.ndarray, scale: float, salt: int) -> np.ndarray:
    """Brightness factor [N] around 1 for a texture ``kind`` at surface coordinates (u, v) in
    metres."""
    if kind == "tiles":
        iu, iv = np.floor(u / scale), np.floor(v / scale)
        grout = (np.abs(u / scale - np.round(u / scale)) < 0.03) | (
            np.abs(v / scale - np.round(v / scale)) < 0.03
        )
        return np.where(grout, 0.55, 0.85 + 0.3 * ((iu + iv) % 2) * 0.5 + 0.1 * _hash(iu, iv, salt))
    if kind == "planks":
        row = np.floor(v / scale)
        seam = np.abs(v / scale - np.round(v / scale)) < 0.04
        grain = 0.06 * np.sin(u * 40.0 + 7.0 * _hash(row, row, salt))
        return np.where(
            seam, 0.5, 0.8 + 0.35 * _hash(row, np.floor(u / (6 * scale) + row * 0.37), salt) + grain
        )
    if kind == "stripes":
        return 0.85 + 0.2 * (np.floor(u / scale) % 2)
    if kind == "grain":
        return 0.85 + 0.15 * np.sin((u + 0.3 * v) / scale * 2 * np.pi)
    return 0.95 + 0.1 * _hash(np.floor(u / 0.5), np.floor(v / 0.5), salt)  # plain, faintly mottled


# --------------------------------------------------------------------------- rendering


def render(scene: Scene, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast ``scene`` into an equirectangular RGB uint8 [H, W, 3] and range depth float32
    [H, W]."""
    height, width = check_size(height, width)
    o, d = _camera_rays(scene, height, width)
    hit = _first_hits(scene, o, d)
    p = o + hit.t[:, None] * d
    rgb = _albedo(scene, hit, p) * _shading(scene, hit.normal, p)[:, None]
    depth = hit.t.copy()
    invalid = _windows(scene, hit, p, d, rgb) | _dropout(scene, height, width)
    depth[invalid] = 0.0
    rgb8 = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return rgb8.reshape(height, width, 3), depth.astype(np.float32).reshape(height, width)


def render_rays(
    scene: Scene, origin: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast ``scene`` along world directions [N, 3] (Z up) from ``origin`` [3] inside its
    main room: RGB uint8 [N, 3] and the distance to the first hit along each (unit-length)
    direction, float32 [N] (0 through a window). What a pinhole or cube-face camera sees; no
    sensor dropout."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    hit = _first_hits(scene, o, d)
    p = o + hit.t[:, None] * d
    rgb = _albedo(scene, hit, p) * _shading(scene, hit.normal, p)[:, None]
    depth = hit.t.copy()
    depth[_windows(scene, hit, p, d, rgb)] = 0.0
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8), depth.astype(np.float32)


def _camera_rays(scene: Scene, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The camera's origin [3] and the world direction [H W, 3] of every pixel."""
    cam_dir = pixel_directions(height, width).reshape(-1, 3)
    c, s = np.cos(scene.yaw), np.sin(scene.yaw)
    # camera frame (x forward, y right, z down) -> world (Z up), then the yaw about Z
    fx, fy, fz = cam_dir[:, 0], -cam_dir[:, 1], -cam_dir[:, 2]
    d = np.stack([c * fx - s * fy, s * fx + c * fy, fz], axis=1)
    return np.asarray(scene.camera, dtype=np.float64), d


@dataclass
class _Hits:
    """The first surface along each ray: distance ``t``, the room's face ``axis`` and ``room``
    it left by, the inward ``normal``, ``surface`` (0 floor, 1 ceiling, 2 wall, 3 furniture) and
    the furniture ``item`` (-1 none)."""

    t: np.ndarray
    axis: np.ndarray
    room: np.ndarray
    normal: np.ndarray
    surface: np.ndarray
    item: np.ndarray


def _first_hits(scene: Scene, o: np.ndarray, d: np.ndarray) -> _Hits:
    n = len(d)
    t, axis, room_box = _room_exit(o, d, scene.rooms)
    sign = np.sign(d[np.arange(n), axis])
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = -sign  # room surfaces face inward
    surface = np.where(axis == 2, np.where(sign < 0, 0, 1), 2)
    item = np.full(n, -1)
    for k, obj in enumerate(scene.furniture):
        if isinstance(obj, Box):
            t_k, ax_k = _hit_box(o, d, obj)
            closer = t_k < t
            nk = np.zeros((int(closer.sum()), 3))
            nk[np.arange(len(nk)), ax_k[closer]] = -np.sign(d[closer, ax_k[closer]])
        else:
            t_k, cap = _hit_cylinder(o, d, obj)
            closer = t_k < t
            p = o + t_k[closer, None] * d[closer]
            radial = np.stack([p[:, 0] - obj.x, p[:, 1] - obj.y, np.zeros(len(p))], 1) / obj.radius
            nk = np.where(cap[closer, None], [[0.0, 0.0, 1.0]], radial)
        t = np.where(closer, t_k, t)
        normal[closer] = nk
        item[closer] = k
        surface[closer] = 3
    return _Hits(t, axis, room_box, normal, surface, item)


def _albedo(scene: Scene, hit: _Hits, p: np.ndarray) -> np.ndarray:
    """The surface colour [N, 3] at the hit points ``p`` [N, 3]."""
    albedo = np.empty((len(p), 3))
    floor, wall, normal = scene.floor, scene.wall, hit.normal
    m = hit.surface == 0
    albedo[m] = np.outer(_pattern(floor.texture, p[m, 0], p[m, 1], floor.scale, 1), floor.color)
    m = hit.surface == 1
    albedo[m] = np.outer(_pattern("plain", p[m, 0], p[m, 1], 1.0, 2), scene.ceiling_color)
    m = hit.surface == 2
    along = np.where(np.abs(normal[m, 0]) > 0.5, p[m, 1], p[m, 0])
    albedo[m] = np.outer(_pattern(wall.texture, along, p[m, 2], wall.scale, 3), wall.color)
    for k, obj in enumerate(scene.furniture):
        m = hit.item == k
        if not m.any():
            continue
        if isinstance(obj, Box):
            along = np.where(np.abs(normal[m, 0]) > 0.5, p[m, 1], p[m, 0])
            albedo[m] = np.outer(
                _pattern(obj.texture, along, p[m, 2], obj.scale, 10 + k), obj.color
            )
        else:
            albedo[m] = np.outer(
                _pattern(
                    "plain", np.arctan2(p[m, 1] - obj.y, p[m, 0] - obj.x), p[m, 2], 0.3, 10 + k
                ),
                obj.color,
            )
    return albedo


def _shading(scene: Scene, normal: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Ambient 0.25 plus the Lambertian light of every point light, [N]."""
    shade = np.full(len(p), 0.25)
    for light in scene.lights:
        to_light = np.array([light.x, light.y, light.z]) - p
        dist2 = np.einsum("ij,ij->i", to_light, to_light)
        lam = np.einsum("ij,ij->i", normal, to_light) / np.sqrt(dist2 + _EPS)
        shade += np.maximum(lam, 0) * light.power / (4.0 + dist2)
    return shade


def _windows(scene: Scene, hit: _Hits, p: np.ndarray, d: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """The rays [N] that leave through a window (no depth); paints their sky into ``rgb``."""
    invalid = np.zeros(len(p), bool)
    for w in scene.windows:  # windows sit on the main room's walls
        on_plane = (
            (hit.surface == 2)
            & (hit.room == 0)
            & (hit.axis == w.axis)
            & (np.abs(p[:, w.axis] - w.value) < 1e-6)
        )
        along = p[:, 1 - w.axis]
        inside = (
            on_plane & (along > w.u[0]) & (along < w.u[1]) & (p[:, 2] > w.z[0]) & (p[:, 2] < w.z[1])
        )
        invalid |= inside
        rgb[inside] = (
            np.stack([0.75 + 0.2 * d[inside, 2]] * 2 + [0.95 + 0.05 * d[inside, 2]], 1) * 1.3
        )
    return invalid


def _dropout(scene: Scene, height: int, width: int) -> np.ndarray:
    """The pixels [H W] inside a :class:`Hole` of the scene."""
    invalid = np.zeros(height * width, bool)
    if scene.dropout:
        v, u = np.divmod(np.arange(height * width), width)
        for hole in scene.dropout:
            du = np.minimum(np.abs(u / width - hole.u), 1 - np.abs(u / width - hole.u))
            invalid |= du**2 + (v / height - hole.v) ** 2 < hole.radius**2
    return invalid


def render_panorama(
    seed: int, index: int, height: int = 256, width: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """Panorama ``index`` of the synthetic set ``seed``: RGB uint8 [H, W, 3], depth float32
    [H, W]."""
    return render(random_scene(np.random.default_rng([int(seed), int(index)])), height, width)


class SyntheticPanoramas(PanoramaDataset):
    """The synthetic data set: panorama ``i`` of a split is :func:`render_panorama`
    ``(seed, offset + i)``.

    Splits are disjoint index ranges: ``train`` ``[0, n_train)``, then ``val``, then ``test``. Items
    are the samples of :class:`sphgnn.data.datasets.PanoramaDataset`. With ``cache_dir`` every
    rendered panorama is kept as an ``.npz`` file (written atomically) and read back next time.

    Rendered panoramas are also kept in this process's memory, up to ``memory_mb`` MiB (the first
    ones read; 0 keeps none), so that later epochs skip the ray caster: the same data, sooner
    (docs/benchmarks.md, Data, has the rates beside a training step's demand). Each read returns
    copies, so nothing done to a sample reaches the next epoch's.
    """

    SPLITS = ("train", "val", "test")
    max_depth = 16.0

    def __init__(
        self,
        split: str = "train",
        seed: int = 0,
        sizes: tuple[int, int, int] = (800, 100, 100),
        height: int = 256,
        width: int = 512,
        cache_dir: str | Path | None = None,
        memory_mb: float = 1024.0,
        **kwargs,
    ):
        super().__init__(height, width, **kwargs)
        if not memory_mb >= 0:
            raise ValueError(f"memory_mb must be a size in MiB >= 0, got {memory_mb!r}")
        if split not in self.SPLITS:
            raise ValueError(f"split must be one of {self.SPLITS}, got {split!r}")
        if len(sizes) != 3 or any(int(k) < 0 for k in sizes):
            raise ValueError(
                f"sizes must be three non-negative counts (train, val, test), got {sizes!r}"
            )
        self.split, self.seed = split, int(seed)
        k = self.SPLITS.index(split)
        self.offset, self.length = int(sum(sizes[:k])), int(sizes[k])
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.memory_bytes = int(memory_mb * 2**20)
        self._kept: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._kept_bytes = 0

    def __len__(self) -> int:
        return self.length

    def name(self, i: int) -> str:
        """The name of panorama ``i``: ``synthetic_s<seed>_<offset + i>`` (six digits)."""
        return f"synthetic_s{self.seed}_{self.offset + i:06d}"

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Panorama ``i``: kept in memory, or rendered (read from ``cache_dir``, where a miss is
        stored) and kept while ``memory_mb`` allows."""
        kept = self._kept.get(i)
        if kept is not None:
            return kept[0].copy(), kept[1].copy()
        rgb, depth = self._load(i)
        size = rgb.nbytes + depth.nbytes
        if self._kept_bytes + size <= self.memory_bytes:
            self._kept[i] = rgb.copy(), depth.copy()
            self._kept_bytes += size
        return rgb, depth

    def _load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Render panorama ``i``, or read it from ``cache_dir`` (where a miss is stored)."""
        path = (
            None
            if self.cache_dir is None
            else self.cache_dir / f"{self.name(i)}_{self.height}x{self.width}.npz"
        )
        if path is not None and path.exists():
            cached = _read_cached(path, (self.height, self.width))
            if cached is not None:
                return cached
            log.warning("re-rendering %s: the cached file is damaged", path)
        rgb, depth = render_panorama(self.seed, self.offset + i, self.height, self.width)
        if path is not None:
            buf = io.BytesIO()
            np.savez_compressed(buf, rgb=rgb, depth=depth)
            atomic_write_bytes(path, buf.getvalue())
        return rgb, depth


def _read_cached(path: Path, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
    """A cached (rgb, depth) pair, or ``None`` if the file is not a complete one of ``size``
    (cut short by a full disk, overwritten, or written by another version: it is rendered
    again; the cache holds nothing that cannot be)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            rgb, depth = f["rgb"], f["depth"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if rgb.shape != (*size, 3) or rgb.dtype != np.uint8 or depth.shape != size:
        return None
    return rgb, depth


__all__ = [
    "Box",
    "Cylinder",
    "Hole",
    "Light",
    "Scene",
    "Surface",
    "SyntheticPanoramas",
    "Vec3",
    "Window",
    "random_scene",
    "render",
    "render_panorama",
    "render_rays",
]
