"""The seeded world: `build_world_spec` gives the arena of walls and boxes as pure data (free-space
queries included), `spawn_world` as textured PyBullet bodies built from short segments and tiles.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msotq.config.sim import WorldConfig

WALL_THICKNESS_M = 0.2
FLOOR_THICKNESS_M = 0.02

# Scenarios that reuse another's walls and blocks (they differ in what moves: SCENARIO_PRESETS).
SCENARIO_LAYOUT = {"crowd": "default"}

FLOOR_MESH_Z_M = 1e-3  # the floor's visual mesh sits this far above the collision plane (no z-fighting)


@dataclass(frozen=True)
class Box:
    """An upright box: centre in world (m), half extents (m) in its own frame, yaw about z."""

    center_m: tuple[float, float, float]
    half_extents_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    kind: str = "block"  # "wall" | "block"

    def footprint_xy(self) -> np.ndarray:
        """The 4 corners (4, 2) of the box seen from above, counter-clockwise."""
        hx, hy = self.half_extents_m[0], self.half_extents_m[1]
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.array(self.center_m[:2])

    def contains_xy(self, xy: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Which of the (N, 2) points lie within `margin_m` of the footprint (N,) bool."""
        d = np.atleast_2d(xy) - np.array(self.center_m[:2])
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        lx = np.abs(d[:, 0] * c + d[:, 1] * s) - self.half_extents_m[0]
        ly = np.abs(-d[:, 0] * s + d[:, 1] * c) - self.half_extents_m[1]
        # Distance from a rectangle: outside part of (lx, ly) plus the inside part.
        outside = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
        inside = np.minimum(np.maximum(lx, ly), 0)
        return (outside + inside) <= margin_m


@dataclass(frozen=True)
class WorldSpec:
    scenario: str
    seed: int
    arena_size_m: float  # square arena [-a/2, a/2]^2, walls on its border
    walls: tuple[Box, ...]
    blocks: tuple[Box, ...]
    a1_start_xyyaw: tuple[float, float, float]
    husky_start_xyyaw: tuple[float, float, float]
    wall_height_m: float = 1.5
    floor_tile_m: float = 2.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def boxes(self) -> tuple[Box, ...]:
        return self.walls + self.blocks

    def is_free(self, xy: np.ndarray, clearance_m: float = 0.0) -> np.ndarray:
        """(N,) bool: points inside the arena and farther than `clearance_m` from every box."""
        p = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        half = self.arena_size_m / 2 - WALL_THICKNESS_M / 2 - clearance_m
        free = (np.abs(p[:, 0]) < half) & (np.abs(p[:, 1]) < half)
        for b in self.boxes:
            free &= ~b.contains_xy(p, clearance_m)
        return free

    def occupancy_grid(self, resolution_m: float, inflation_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Boolean grid (ny, nx) of occupied cells (True) over the arena, and its origin (x0, y0).
        Cell (i, j) covers x0 + j*res .. x0 + (j+1)*res; its centre is tested."""
        key = ("grid", round(resolution_m, 6), round(inflation_m, 6))
        if key not in self._cache:
            n = int(np.ceil(self.arena_size_m / resolution_m))
            x0 = -n * resolution_m / 2
            c = x0 + (np.arange(n) + 0.5) * resolution_m
            X, Y = np.meshgrid(c, c)
            free = self.is_free(np.column_stack([X.ravel(), Y.ravel()]), inflation_m).reshape(n, n)
            self._cache[key] = (~free, np.array([x0, x0]))
        grid, origin = self._cache[key]
        return grid, origin

    def sample_free_points(self, n: int, rng: np.random.Generator, clearance_m: float = 0.5,
                           max_tries: int = 10000) -> np.ndarray:
        """`n` uniformly drawn (x, y) points at least `clearance_m` from walls and boxes."""
        out: list[np.ndarray] = []
        half = self.arena_size_m / 2
        tries = 0
        while sum(len(o) for o in out) < n and tries < max_tries:
            cand = rng.uniform(-half, half, size=(max(4 * n, 16), 2))
            out.append(cand[self.is_free(cand, clearance_m)])
            tries += 1
        pts = np.concatenate(out) if out else np.zeros((0, 2))
        if len(pts) < n:
            raise ValueError(f"world '{self.scenario}': found only {len(pts)} free points of {n}")
        return pts[:n]


# ---------------------------------------------------------------- generation (pure)

def _segmented_wall(p0: np.ndarray, p1: np.ndarray, height_m: float, segment_m: float) -> list[Box]:
    """A straight wall from p0 to p1 as segments no longer than `segment_m`."""
    length = float(np.linalg.norm(p1 - p0))
    n = max(1, int(np.ceil(length / segment_m - 1e-9)))
    yaw = float(np.arctan2(p1[1] - p0[1], p1[0] - p0[0]))
    seg = length / n
    out = []
    for k in range(n):
        c = p0 + (p1 - p0) * (k + 0.5) / n
        out.append(Box((float(c[0]), float(c[1]), height_m / 2), (seg / 2, WALL_THICKNESS_M / 2, height_m / 2),
                       yaw, "wall"))
    return out


def _perimeter(a: float, height_m: float, segment_m: float) -> list[Box]:
    h = a / 2
    corners = [np.array(c, dtype=float) for c in ((-h, -h), (h, -h), (h, h), (-h, h))]
    walls: list[Box] = []
    for i in range(4):
        walls += _segmented_wall(corners[i], corners[(i + 1) % 4], height_m, segment_m)
    return walls


def _random_blocks(rng: np.random.Generator, n: int, cfg: WorldConfig, walls: list[Box], a: float,
                   keep_free: list[np.ndarray], keep_radius_m: float) -> list[Box]:
    """Place up to `n` boxes of varied size, not overlapping walls, each other or the start area."""
    blocks: list[Box] = []
    half = a / 2 - 1.0
    for _ in range(n * 30):
        if len(blocks) >= n:
            break
        sx, sy = rng.uniform(*cfg.block_size_m, size=2)
        hz = rng.uniform(*cfg.block_height_m)
        c = rng.uniform(-half, half, size=2)
        b = Box((float(c[0]), float(c[1]), hz / 2), (sx / 2, sy / 2, hz / 2), float(rng.uniform(0, np.pi)))
        corners = b.footprint_xy()
        probe = np.vstack([corners, c[None, :]])
        # A 1 m gap to every other box keeps passages open for the Husky and the A1.
        if any(o.contains_xy(probe, 1.0).any() for o in walls + blocks):
            continue
        if any(b.contains_xy(k[None, :], keep_radius_m)[0] for k in keep_free):
            continue
        if np.any(np.abs(corners) > a / 2 - 0.8):
            continue
        blocks.append(b)
    return blocks


def build_world_spec(cfg: WorldConfig, seed: int) -> WorldSpec:
    """The arena for `cfg.scenario` (default, corridor, blocks, open; crowd is default's layout) and `seed`:
    walls, boxes, and the A1 near the west wall facing east with the Husky `start_distance` ahead of it."""
    layout = SCENARIO_LAYOUT.get(cfg.scenario, cfg.scenario)
    rng = np.random.default_rng([seed, _scenario_code(layout)])
    a = cfg.arena_size_m
    hgt, seg = cfg.wall_height_m, cfg.wall_segment_m
    walls = _perimeter(a, hgt, seg)
    a1_xy = np.array([-a / 2 + 2.0, 0.0])
    husky_xy = a1_xy + np.array([3.0, 0.0])
    keep = [a1_xy, husky_xy, (a1_xy + husky_xy) / 2]
    n_blocks = cfg.n_blocks
    if layout == "default":
        # Two interior walls with gaps, so the target can pass behind them.
        q = a / 4
        walls += _segmented_wall(np.array([-q * 0.3, q * 0.4]), np.array([-q * 0.3, a / 2]), hgt, seg)
        walls += _segmented_wall(np.array([q, -a / 2]), np.array([q, -q * 0.6]), hgt, seg)
    elif layout == "corridor":
        w = 1.5  # half width of the corridor along x
        for y in (-w, w):
            # Each corridor wall has two door openings of 2 m.
            xs = [-a / 2, -a / 6 - 1, -a / 6 + 1, a / 6 - 1, a / 6 + 1, a / 2]
            for x0, x1 in ((xs[0], xs[1]), (xs[2], xs[3]), (xs[4], xs[5])):
                walls += _segmented_wall(np.array([x0, y]), np.array([x1, y]), hgt, seg)
        n_blocks = max(2, n_blocks // 3)
    elif layout == "blocks":
        n_blocks = 2 * n_blocks
    elif layout == "open":
        n_blocks = min(3, n_blocks)
    blocks = _random_blocks(rng, n_blocks, cfg, walls, a, keep, cfg.start_clearance_m)
    if layout == "corridor":
        # Blocks only in the side rooms: one in the corridor could close it to the Husky.
        blocks = [b for b in blocks if np.all(np.abs(b.footprint_xy()[:, 1]) > 1.5)]
    return WorldSpec(cfg.scenario, seed, a, tuple(walls), tuple(blocks),
                     (float(a1_xy[0]), float(a1_xy[1]), 0.0), (float(husky_xy[0]), float(husky_xy[1]), 0.0),
                     hgt, cfg.floor_tile_m)


def _scenario_code(name: str) -> int:
    return int(hashlib.sha1(name.encode()).hexdigest()[:8], 16)


# ---------------------------------------------------------------- textures

def make_texture(rng: np.random.Generator, size_px: int) -> np.ndarray:
    """A high-contrast random RGB pattern (size, size, 3) uint8 of blobs, bars and speckle, corner-rich
    and non-repeating so that ORB and KLT lock on at every scale."""
    img = np.empty((size_px, size_px, 3), np.uint8)
    base = rng.integers(30, 226, size=3)
    img[:] = base
    n_rect = int(rng.integers(12, 30))
    for _ in range(n_rect):
        w, h = rng.integers(size_px // 16, size_px // 3, size=2)
        x, y = rng.integers(0, size_px, size=2)
        col = rng.integers(0, 256, size=3)
        if rng.random() < 0.5:
            col = 255 - base + rng.integers(-30, 30, size=3)  # contrast against the ground colour
        img[y:y + h, x:x + w] = np.clip(col, 0, 255)
    # Fine speckle so that close-up views still have texture.
    speckle = rng.random((size_px // 4, size_px // 4)) < 0.25
    speckle = np.kron(speckle, np.ones((4, 4), bool))
    img[speckle] = (255 - img[speckle].astype(np.int16)).clip(0, 255).astype(np.uint8)
    return img


def texture_files(n: int, size_px: int, seed: int, cache_dir: str | Path | None = None) -> list[Path]:
    """Write (or reuse) `n` PNG textures in the cache folder and return their paths."""
    import cv2

    d = Path(cache_dir) if cache_dir else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "msotq" / "textures"
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, 7919])
    paths = []
    for k in range(n):
        img = make_texture(rng, size_px)
        p = d / f"tex_s{seed}_n{size_px}_{k}.png"
        if not p.exists():
            tmp = p.with_suffix(f".{os.getpid()}.tmp.png")
            cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            os.replace(tmp, p)  # atomic: parallel runs never read a half-written file
        paths.append(p)
    return paths


def texture_atlas(paths: list[Path], cache_dir: str | Path | None = None) -> tuple[Path, int]:
    """Tile the textures into one square atlas image (n x n cells); return its path and n."""
    import cv2

    n = int(np.ceil(np.sqrt(len(paths))))
    imgs = [cv2.imread(str(p)) for p in paths]
    px = imgs[0].shape[0]
    atlas = np.zeros((n * px, n * px, 3), np.uint8)
    for k in range(n * n):
        i, j = divmod(k, n)
        atlas[i * px:(i + 1) * px, j * px:(j + 1) * px] = imgs[k % len(imgs)]
    p = paths[0].parent / f"atlas_{paths[0].stem}_{len(paths)}.png"
    if not p.exists():
        tmp = p.with_suffix(f".{os.getpid()}.tmp.png")
        cv2.imwrite(str(tmp), atlas)
        os.replace(tmp, p)
    return p, n


def floor_mesh(arena_m: float, tile_m: float, n_cells: int, rng: np.random.Generator
               ) -> tuple[list[list[float]], list[int], list[list[float]], list[list[float]]]:
    """Vertices, triangle indices, UVs and normals of a floor of square tiles at z = 0, each tile
    showing one random cell of an n_cells x n_cells texture atlas."""
    n = int(np.ceil(arena_m / tile_m))
    x0 = -n * tile_m / 2
    verts, idx, uvs = [], [], []
    inset = 0.5 / 256  # keep samples off the neighbouring atlas cell
    for i in range(n):
        for j in range(n):
            ci, cj = rng.integers(n_cells, size=2)
            u0, v0 = cj / n_cells + inset, ci / n_cells + inset
            u1, v1 = (cj + 1) / n_cells - inset, (ci + 1) / n_cells - inset
            xa, ya = x0 + i * tile_m, x0 + j * tile_m
            b = len(verts)
            verts += [[xa, ya, 0.0], [xa + tile_m, ya, 0.0], [xa + tile_m, ya + tile_m, 0.0], [xa, ya + tile_m, 0.0]]
            uvs += [[u0, v0], [u1, v0], [u1, v1], [u0, v1]]
            idx += [b, b + 1, b + 2, b, b + 2, b + 3]
    normals = [[0.0, 0.0, 1.0]] * len(verts)
    return verts, idx, uvs, normals


def boxes_mesh(boxes: tuple[Box, ...], n_cells: int, rng: np.random.Generator
               ) -> tuple[list[list[float]], list[int], list[list[float]], list[list[float]]]:
    """One triangle mesh (world coordinates) of the four sides and the top of every box, each
    face mapped to one random cell of the texture atlas (u along the face, v up)."""
    verts: list[list[float]] = []
    idx: list[int] = []
    uvs: list[list[float]] = []
    normals: list[list[float]] = []
    inset = 0.5 / 256
    for box in boxes:
        c = np.array(box.center_m)
        R = np.array([[np.cos(box.yaw_rad), -np.sin(box.yaw_rad), 0], [np.sin(box.yaw_rad), np.cos(box.yaw_rad), 0],
                      [0, 0, 1.0]])
        hx, hy, hz = box.half_extents_m
        corners = {(sx, sy, sz): c + R @ np.array([sx * hx, sy * hy, sz * hz])
                   for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)}
        # Each face as 4 corners counter-clockwise seen from outside, and its outward normal.
        faces = [
            ([(1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1)], R[:, 0]),
            ([(-1, 1, -1), (-1, -1, -1), (-1, -1, 1), (-1, 1, 1)], -R[:, 0]),
            ([(1, 1, -1), (-1, 1, -1), (-1, 1, 1), (1, 1, 1)], R[:, 1]),
            ([(-1, -1, -1), (1, -1, -1), (1, -1, 1), (-1, -1, 1)], -R[:, 1]),
            ([(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)], R[:, 2]),
        ]
        for keys, n in faces:
            ci, cj = rng.integers(n_cells, size=2)
            u0, v0 = cj / n_cells + inset, ci / n_cells + inset
            u1, v1 = (cj + 1) / n_cells - inset, (ci + 1) / n_cells - inset
            b = len(verts)
            verts += [corners[k].tolist() for k in keys]
            uvs += [[u0, v0], [u1, v0], [u1, v1], [u0, v1]]
            normals += [n.tolist()] * 4
            idx += [b, b + 1, b + 2, b, b + 2, b + 3]
    return verts, idx, uvs, normals


# ---------------------------------------------------------------- PyBullet

@dataclass(frozen=True)
class WorldBodies:
    """PyBullet ids of what `spawn_world` created, and each body's LiDAR reflectivity (0..1)."""

    floor_id: int
    wall_ids: tuple[int, ...]
    block_ids: tuple[int, ...]
    mesh_ids: tuple[int, ...]  # visual-only meshes: the floor tiles and all box faces
    reflectivity: dict[int, float]
    # Per visual mesh: its world triangles (T, 3, 3) and their atlas UVs (T, 3, 2); the atlas image.
    mesh_triangles: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    atlas_path: Path | None = None


def spawn_world(client: int, spec: WorldSpec, rng: np.random.Generator, texture_px: int = 256,
                texture_variants: int = 12, texture_cache_dir: str | Path | None = None) -> WorldBodies:
    """Create `spec` in `client`: a ground plane and static collision boxes, drawn by two visual-only
    meshes with random textures, since the renderer's cost grows with bodies far more than triangles."""
    import pybullet as pb

    tex_paths = texture_files(texture_variants, texture_px, spec.seed, texture_cache_dir)
    reflectivity: dict[int, float] = {}

    plane_col = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    floor = pb.createMultiBody(0, plane_col, -1, [0, 0, 0], physicsClientId=client)
    pb.changeVisualShape(floor, -1, rgbaColor=[0, 0, 0, 0], physicsClientId=client)
    reflectivity[floor] = 0.3

    # The floor is ONE visual mesh of tiles, each mapped to a random cell of a texture atlas:
    # the tiny renderer's cost grows with the number of bodies, not with triangles.
    atlas_path, n_cells = texture_atlas(tex_paths, texture_cache_dir)
    atlas_id = pb.loadTexture(str(atlas_path), physicsClientId=client)
    verts, idx, uvs, normals = floor_mesh(spec.arena_size_m, spec.floor_tile_m, n_cells, rng)
    floor_vis = pb.createVisualShape(pb.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, normals=normals,
                                     physicsClientId=client)
    floor_mesh_id = pb.createMultiBody(0, -1, floor_vis, [0, 0, FLOOR_MESH_Z_M], physicsClientId=client)
    pb.changeVisualShape(floor_mesh_id, -1, textureUniqueId=atlas_id, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    meshes = [floor_mesh_id]
    tri_uv = [_triangles_uv(verts, idx, uvs, (0.0, 0.0, FLOOR_MESH_Z_M))]

    # Walls and blocks: a collision-only body each (for rays, contacts and reflectivity), and
    # all of their faces in ONE visual mesh, each face showing a random atlas cell.
    def make_box(box: Box) -> int:
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(box.half_extents_m), physicsClientId=client)
        q = pb.getQuaternionFromEuler([0, 0, box.yaw_rad])
        b = pb.createMultiBody(0, col, -1, list(box.center_m), q, physicsClientId=client)
        # Without a visual shape PyBullet draws the collision box; alpha 0 makes the tiny
        # renderer skip it (else it z-fights with the textured mesh and costs a body's render).
        pb.changeVisualShape(b, -1, rgbaColor=[1, 1, 1, 0], physicsClientId=client)
        reflectivity[b] = float(rng.uniform(0.2, 0.9))
        return b

    walls = tuple(make_box(w) for w in spec.walls)
    blocks = tuple(make_box(b) for b in spec.blocks)
    verts, idx, uvs, normals = boxes_mesh(spec.boxes, n_cells, rng)
    box_vis = pb.createVisualShape(pb.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, normals=normals,
                                   physicsClientId=client)
    boxes_mesh_id = pb.createMultiBody(0, -1, box_vis, [0, 0, 0], physicsClientId=client)
    pb.changeVisualShape(boxes_mesh_id, -1, textureUniqueId=atlas_id, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
    meshes.append(boxes_mesh_id)
    tri_uv.append(_triangles_uv(verts, idx, uvs, (0.0, 0.0, 0.0)))
    return WorldBodies(floor, walls, blocks, tuple(meshes), reflectivity, tuple(tri_uv), atlas_path)


def _triangles_uv(verts: list, idx: list, uvs: list, offset_m: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A mesh's triangles (T, 3, 3) moved by `offset_m` and their vertices' UVs (T, 3, 2)."""
    tri = np.reshape(idx, (-1, 3))
    return np.asarray(verts, float)[tri] + offset_m, np.asarray(uvs, float)[tri]
