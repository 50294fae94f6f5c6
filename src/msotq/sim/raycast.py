"""Ray casting for the sensors: `PybulletCaster` (Bullet's `rayTestBatch`, the reference) and
`EmbreeCaster` (the bodies' collision shapes as Embree triangle scenes); both return `RayHits`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import pybullet as pb
from embreex import mesh_construction, rtcore_scene
from scipy.spatial import ConvexHull, HalfspaceIntersection

from msotq import _core

RAY_BATCH_MAX = 16383  # rayTestBatch returns at most this many results per call
# Box corners and the 12 outward-facing triangles (counter-clockwise seen from outside).
_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_BOX_TRIS = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
_BACKFACE_STEP_M = 1e-4  # how far past a back face a ray goes on
_MAX_BACKFACES = 6  # back faces one ray may pass (it starts inside at most a few shapes)


@dataclass(frozen=True)
class RayHits:
    """Per ray: range from the ray's origin (inf: no hit), body id and link (-1: none), and
    the unit surface normal in the world (zeros where nothing is hit); from Embree also the hit
    triangle (`EmbreeCaster.spans` numbering, -1: none) and its barycentric coordinates (u, v)."""

    range_m: np.ndarray
    body_id: np.ndarray
    link: np.ndarray
    normal_w: np.ndarray
    triangle: np.ndarray | None = None
    bary: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def hit(self) -> np.ndarray:
        return self.body_id >= 0


class RayCaster(Protocol):
    def cast(self, origin_w: np.ndarray, dirs_w: np.ndarray, near_m: float, far_m: float) -> RayHits:
        """Cast unit rays `dirs_w` (N, 3) from `origin_w` (3,) between `near_m` and `far_m`."""


class PybulletCaster:
    """Bullet's ray test against the collision shapes whose group meets `ray_mask`."""

    def __init__(self, client: int, ray_mask: int, threads: int = 0) -> None:
        self.client, self.ray_mask, self.threads = client, ray_mask, threads

    def cast(self, origin_w: np.ndarray, dirs_w: np.ndarray, near_m: float, far_m: float) -> RayHits:
        start, end = origin_w + dirs_w * near_m, origin_w + dirs_w * far_m
        results = []
        for i in range(0, len(dirs_w), RAY_BATCH_MAX):
            results += pb.rayTestBatch(start[i:i + RAY_BATCH_MAX], end[i:i + RAY_BATCH_MAX], numThreads=self.threads,
                                       collisionFilterMask=self.ray_mask, physicsClientId=self.client)
        if not results:
            return RayHits(np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)))
        # One transpose in C (zip) instead of a Python loop per field: a sweep is 16k rays.
        uid_t, link_t, frac_t, _, normal_t = zip(*results)
        uid = np.array(uid_t, dtype=np.int64)
        hit = uid >= 0
        rng_m = np.where(hit, near_m + np.array(frac_t) * (far_m - near_m), np.inf)
        return RayHits(rng_m, uid, np.where(hit, np.array(link_t, dtype=np.int64), -1), np.array(normal_t, float))


# ---------------------------------------------------------------- collision shapes as triangles

def _pose(pos: object, quat_xyzw: object) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _hull_triangles(vertices: np.ndarray, margin_m: float) -> np.ndarray:
    """Outward triangles (T, 3, 3) of the convex hull of `vertices`, grown by Bullet's collision margin."""
    hull = ConvexHull(vertices)
    eq = hull.equations.copy()  # n . x + d <= 0 inside, n unit
    eq[:, 3] -= margin_m
    grown = HalfspaceIntersection(eq, vertices.mean(axis=0)).intersections
    hull = ConvexHull(grown)
    tris = grown[hull.simplices]
    # Orient each triangle so that its normal points along its facet's outward normal.
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    flip = np.einsum("ij,ij->i", n, hull.equations[:, :3]) < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    return tris


def _plane_triangles(normal: np.ndarray, half_size_m: float) -> np.ndarray:
    """Two triangles of a square `half_size_m` around the origin of a plane through it, facing `normal`."""
    n = normal / np.linalg.norm(normal)
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c = half_size_m * np.array([-u - v, u - v, u + v, -u + v])
    return np.array([[c[0], c[1], c[2]], [c[0], c[2], c[3]]])


def capsule_triangles(radius_m: float, length_m: float, n_az: int = 48, n_cap: int = 12) -> np.ndarray:
    """Outward triangles (T, 3, 3) of a capsule along z (a cylinder `length_m` long capped by hemispheres;
    a sphere at length 0), inscribed in it with `n_az` steps round and `n_cap` rings per cap."""
    el = np.concatenate([np.linspace(-np.pi / 2, 0.0, n_cap + 1), np.linspace(0.0, np.pi / 2, n_cap + 1)])
    dz = np.concatenate([np.full(n_cap + 1, -length_m / 2), np.full(n_cap + 1, length_m / 2)])
    az = 2 * np.pi * np.arange(n_az) / n_az
    ring = np.stack([np.cos(el)[:, None] * np.cos(az), np.cos(el)[:, None] * np.sin(az),
                     np.repeat(np.sin(el)[:, None], n_az, axis=1)], axis=-1) * radius_m
    ring[..., 2] += dz[:, None]
    a, b = np.arange(n_az), (np.arange(n_az) + 1) % n_az
    tris = []
    for k in range(len(el) - 1):
        lo, hi = ring[k], ring[k + 1]
        tris += [np.stack([lo[a], lo[b], hi[b]], axis=1), np.stack([lo[a], hi[b], hi[a]], axis=1)]
    t = np.concatenate(tris)
    # Drop the slivers at the poles and in the zero-height band, then turn every face outward (convex).
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    t = t[np.linalg.norm(n, axis=1) > 1e-12 * max(radius_m, 1e-9) ** 2]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    flip = np.einsum("ij,ij->i", n, t.mean(axis=1)) < 0
    t[flip] = t[flip][:, [0, 2, 1]]
    return t


def primitive_triangles(geom: int, dims: np.ndarray) -> np.ndarray | None:
    """A box, sphere or capsule (Bullet's dimensions: full extents; radius; length, radius) as outward
    triangles in its own frame; None for another geometry."""
    if geom == pb.GEOM_BOX:
        return (_BOX_CORNERS * dims / 2)[_BOX_TRIS]
    if geom == pb.GEOM_SPHERE:
        return capsule_triangles(float(dims[0]), 0.0)
    if geom == pb.GEOM_CAPSULE:
        return capsule_triangles(float(dims[1]), float(dims[0]))
    return None


def link_triangles(client: int, body: int, link: int, plane_half_size_m: float) -> np.ndarray:
    """The link's collision shapes as outward triangles (T, 3, 3) in its centre-of-mass frame."""
    margin = pb.getDynamicsInfo(body, link, physicsClientId=client)[-1]
    out = []
    for k, shape in enumerate(pb.getCollisionShapeData(body, link, physicsClientId=client)):
        geom, dims, T_local = shape[2], np.array(shape[3]), _pose(shape[5], shape[6])
        tris = primitive_triangles(geom, dims)
        if tris is None and geom == pb.GEOM_PLANE:
            tris = _plane_triangles(np.array(shape[3]), plane_half_size_m)
        elif tris is None and geom == pb.GEOM_MESH:
            _, verts = pb.getMeshData(body, link, collisionShapeIndex=k, physicsClientId=client)
            # getMeshData gives the vertices in the link's frame already.
            tris, T_local = _hull_triangles(np.array(verts, float), margin), np.eye(4)
        elif tris is None:
            raise ValueError(f"EmbreeCaster: body {body} link {link} has collision geometry type {geom}; "
                             f"expected a box, a sphere, a capsule, a plane or a convex mesh")
        out.append(tris @ T_local[:3, :3].T + T_local[:3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3, 3))



def read_stl(path: str | Path) -> np.ndarray:
    """Triangles (T, 3, 3) of a binary or ASCII STL file."""
    data = Path(path).read_bytes()
    n = int(np.frombuffer(data[80:84], np.uint32)[0]) if len(data) >= 84 else -1
    if len(data) == 84 + 50 * n:
        rec = np.frombuffer(data[84:], np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
        return rec["v"].astype(float)
    v = [line.split()[1:4] for line in data.decode("ascii", "replace").splitlines() if line.strip().startswith("vertex")]
    if not v or len(v) % 3:
        raise ValueError(f"{path}: not an STL file (expected a binary header or ASCII 'vertex' lines)")
    return np.array(v, float).reshape(-1, 3, 3)


def link_visual_triangles(client: int, body: int, link: int) -> np.ndarray:
    """The link's visual shapes (STL meshes, boxes, spheres, capsules) as triangles (T, 3, 3) in its
    centre-of-mass frame, none if it is drawn fully transparent."""
    return link_visual_mesh(client, body, link)[0]


def vertex_normals(geom: int, tris: np.ndarray) -> np.ndarray:
    """Unit normals (T, 3, 3) at the corners of a shape's triangles in its own frame, as the tiny renderer
    gives them: a mesh's face normal; on a primitive (box, sphere, capsule) the direction to the corner."""
    if geom == pb.GEOM_MESH:
        return np.repeat(_normals(tris)[:, None], 3, axis=1)
    return tris / np.linalg.norm(tris, axis=-1, keepdims=True)


def link_visual_mesh(client: int, body: int, link: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`link_visual_triangles`, each triangle's URDF material colour, RGBA in 0..1 (T, 4), and its
    corners' normals (T, 3, 3) in the same frame (`vertex_normals`)."""
    out, rgba, normals = [], [], []
    for v in pb.getVisualShapeData(body, physicsClientId=client):
        if v[1] != link or v[7][3] == 0:
            continue
        tris = read_stl(v[4].decode()) * np.array(v[3]) if v[2] == pb.GEOM_MESH else primitive_triangles(v[2], np.array(v[3]))
        if tris is None:
            raise ValueError(f"EmbreeCaster: body {body} link {link} has visual geometry type {v[2]}; "
                             f"expected a mesh, a box, a sphere or a capsule")
        T_link_visual = _pose(v[5], v[6])
        out.append(tris @ T_link_visual[:3, :3].T + T_link_visual[:3, 3])
        rgba.append(np.tile(np.asarray(v[7], float), (len(tris), 1)))
        normals.append(vertex_normals(v[2], tris) @ T_link_visual[:3, :3].T)
    if not out:
        return np.zeros((0, 3, 3)), np.zeros((0, 4)), np.zeros((0, 3, 3))
    # Visual frames are given in the URDF link frame; the caster carries links in their centre-of-mass frame.
    if link >= 0:
        s = pb.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=client)
        T_com_link = np.linalg.inv(_pose(s[0], s[1])) @ _pose(s[4], s[5])
    else:
        info = pb.getDynamicsInfo(body, -1, physicsClientId=client)
        T_com_link = np.linalg.inv(_pose(info[3], info[4]))
    tris = np.concatenate(out)
    return (tris @ T_com_link[:3, :3].T + T_com_link[:3, 3], np.concatenate(rgba),
            np.concatenate(normals) @ T_com_link[:3, :3].T)


def link_pose(client: int, body: int, link: int) -> np.ndarray:
    """World pose of a link's centre-of-mass frame (the frame its collision shapes are given in)."""
    if link < 0:
        return _pose(*pb.getBasePositionAndOrientation(body, physicsClientId=client))
    s = pb.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=client)
    return _pose(s[0], s[1])


def _normals(tris: np.ndarray) -> np.ndarray:
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


class _Scene:
    """One Embree scene of outward triangles whose rays pass through back faces, as Bullet's do out of a
    shape they start in; per-triangle body, link and normal tables end in a "no hit" row (primitive -1)."""

    def __init__(self, tris: np.ndarray, body: np.ndarray, link: np.ndarray, pass_back_faces: bool = True,
                 first_id: int = 0) -> None:
        self.scene = rtcore_scene.EmbreeScene()
        self.pass_back_faces = pass_back_faces
        self.first_id = first_id  # the caster-wide number of this scene's first triangle
        self.vertex_normals: np.ndarray | None = None  # (T, 3, 3): a surface cast interpolates them
        mesh_construction.TriangleMesh(self.scene, np.ascontiguousarray(tris, np.float32))
        self.normal = np.vstack([_normals(tris), np.zeros((1, 3))])
        self.body = np.append(np.asarray(body, np.int64), -1)
        self.link = np.append(np.asarray(link, np.int64), -1)

    def cast(self, start: np.ndarray, dirs: np.ndarray, length_m: np.ndarray,
             bary: bool = False) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """Distance (float32) from `start` (N, 3) along `dirs` to the first front face within `length_m`
        (all float32; inf: none), that face's triangle index (-1: none) and, if asked, its barycentric
        coordinates (u, v) (a scene that passes back faces gives them only for a first hit)."""
        r = self.scene.run(start, dirs, dists=length_m.copy(), output=1)  # Embree writes tfar into dists
        prim, dist = r["primID"], r["tfar"]
        # Embree's Ng is the triangle's outward cross product (zero on a miss): along the ray on a back face.
        if self.pass_back_faces and np.einsum("ij,ij->i", r["Ng"], dirs).max(initial=0.0) > 0:
            self._pass_back_faces(start, dirs, length_m, prim, dist, r["Ng"])
        dist[prim < 0] = np.inf
        return dist, prim, (r["u"], r["v"]) if bary else None

    def _pass_back_faces(self, start: np.ndarray, dirs: np.ndarray, length_m: np.ndarray, prim: np.ndarray,
                         dist: np.ndarray, ng: np.ndarray) -> None:
        """Rays that met a back face (they start inside a shape) go on just past it, a few times at most."""
        back = np.flatnonzero((prim >= 0) & (np.einsum("ij,ij->i", ng, dirs) > 0))
        for _ in range(_MAX_BACKFACES):
            if len(back) == 0:
                return
            offset = dist[back].astype(np.float64) + _BACKFACE_STEP_M
            d_b = dirs[back]
            r = self.scene.run((start[back] + d_b * offset[:, None]).astype(np.float32), d_b,
                               dists=(length_m[back] - offset).astype(np.float32), output=1)
            p = r["primID"]
            prim[back] = p
            dist[back] = np.where(p >= 0, offset + r["tfar"], np.inf)
            again = (p >= 0) & (np.einsum("ij,ij->i", r["Ng"], d_b) > 0)
            back = back[again]
        prim[back] = -1  # still inside after that many faces: report no hit


@dataclass(frozen=True)
class _MovingBody:
    """A moving body: a scene per link in the link's frame, and bounding spheres (centres (L, 3) in
    the links' frames and radii (L,); for the whole body, centre in the base's frame and radius)."""

    body: int
    links: tuple[int, ...]
    scenes: tuple[_Scene, ...]
    centres: np.ndarray
    radii_m: np.ndarray
    body_sphere: tuple[np.ndarray, float]


def _rotate(quat_xyzw: tuple[float, ...], v: np.ndarray) -> np.ndarray:
    """`v` rotated by a unit quaternion, in scalars (a numpy matrix costs more for one vector)."""
    x, y, z, w = quat_xyzw
    vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
    # v + 2 q x (q x v + w v)
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return np.array([vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx])


def _cos_within(origin: np.ndarray, centres: np.ndarray, radii_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (K, 3) from `origin` to sphere centres, and the cosine of each sphere's angular
    radius seen from there (-1 where the origin is inside: every direction)."""
    w = centres - origin
    d = np.sqrt(np.einsum("ij,ij->i", w, w))
    inside = d <= radii_m
    d = np.where(inside, 1.0, d)
    return w / d[:, None], np.where(inside, -1.0, np.sqrt(np.maximum(0.0, 1.0 - (radii_m / d) ** 2)))


class EmbreeCaster:
    """Embree over the collision shapes of PyBullet bodies: the static ones in one world-frame scene,
    each link of a moving one in a scene of its own frame that its rays are carried into (an instance)."""

    def __init__(self, client: int, static: list[tuple[np.ndarray, int, int]],
                 moving: dict[int, list[tuple[int, np.ndarray]]], pass_back_faces: bool = True,
                 reach_m: dict[int, float] | None = None,
                 vertex_normals: dict[tuple[int, int], np.ndarray] | None = None) -> None:
        """`static`: (world triangles (T, 3, 3), body, link); `moving`: per body, (link, triangles in the link's
        inertial frame); `reach_m`: per swinging body, a radius about its base holding it in any pose;
        `vertex_normals`: per moving (body, link), its corners' normals (T, 3, 3) for a surface cast."""
        vertex_normals = vertex_normals or {}
        reach_m = reach_m or {}
        self.client = client
        self.hidden: set[int] = set()  # moving bodies the rays pass through (a hidden target)
        self.world_by_footprints = False  # the cameras cast the static scene with `cast_pinhole`
        static = [(t, b, k) for t, b, k in static if len(t)]
        # The static world triangles, for `cast_pinhole`'s footprints.
        self._static_tris = np.ascontiguousarray(np.concatenate([t for t, _, _ in static]), float) if static else None
        self._static = _Scene(np.concatenate([t for t, _, _ in static]),
                              np.concatenate([np.full(len(t), b) for t, b, _ in static]),
                              np.concatenate([np.full(len(t), k) for t, _, k in static]), pass_back_faces) if static else None
        # (body, link, first triangle number, triangle count) per shape, in the numbering of `RayHits.triangle`.
        self.spans: list[tuple[int, int, int, int]] = []
        for t, b, k in static:
            self.spans.append((b, k, sum(s[3] for s in self.spans), len(t)))
        self._moving: list[_MovingBody] = []
        for b, shapes in moving.items():
            links, scenes, spheres, pts_base = [], [], [], []
            T_base_inv = np.linalg.inv(link_pose(client, b, -1))
            for k, t in shapes:
                if len(t) == 0:
                    continue
                pts = t.reshape(-1, 3)
                centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
                radius = float(np.linalg.norm(pts - centre, axis=1).max())
                links.append(k)
                first = sum(s[3] for s in self.spans)
                self.spans.append((b, k, first, len(t)))
                scenes.append(_Scene(t, np.full(len(t), b), np.full(len(t), k), pass_back_faces, first))
                scenes[-1].vertex_normals = vertex_normals.get((b, k))
                spheres.append((centre, radius))
                T = T_base_inv @ link_pose(client, b, k)
                pts_base.append((T[:3, :3] @ centre + T[:3, 3], radius))
            if not links:
                continue
            c = np.mean([p for p, _ in pts_base], axis=0)
            # Joints move links within their own spheres (wheels spin about their centres).
            r = max(float(np.linalg.norm(p - c)) + rad for p, rad in pts_base)
            if b in reach_m:
                c, r = np.zeros(3), reach_m[b]
            self._moving.append(_MovingBody(b, tuple(links), tuple(scenes), np.array([s[0] for s in spheres]),
                                            np.array([s[1] for s in spheres]), (c, r)))

    @staticmethod
    def from_collision_shapes(client: int, static_bodies: list[int], moving_bodies: list[int],
                              plane_half_size_m: float = 500.0, reach_m: dict[int, float] | None = None) -> "EmbreeCaster":
        """The bodies' collision shapes, as Bullet's ray test sees them."""
        static = []
        for b in static_bodies:
            for k in range(-1, pb.getNumJoints(b, physicsClientId=client)):
                t, T = link_triangles(client, b, k, plane_half_size_m), link_pose(client, b, k)
                static.append((t @ T[:3, :3].T + T[:3, 3], b, k))
        moving = {b: [(k, link_triangles(client, b, k, plane_half_size_m))
                      for k in range(-1, pb.getNumJoints(b, physicsClientId=client))] for b in moving_bodies}
        return EmbreeCaster(client, static, moving, reach_m=reach_m)

    @staticmethod
    def from_visual_shapes(client: int, static_meshes: list[tuple[np.ndarray, int]],
                           moving_bodies: list[int], reach_m: dict[int, float] | None = None) -> "EmbreeCaster":
        """What the renderer draws: `static_meshes` (world triangles, body) and the moving bodies'
        visual meshes; every face counts, front or back, as in the tiny renderer."""
        meshes = {b: [(k, link_visual_mesh(client, b, k)) for k in range(-1, pb.getNumJoints(b, physicsClientId=client))]
                  for b in moving_bodies}
        return EmbreeCaster(client, [(t, b, -1) for t, b in static_meshes],
                            {b: [(k, m[0]) for k, m in links] for b, links in meshes.items()}, pass_back_faces=False,
                            reach_m=reach_m, vertex_normals={(b, k): m[2] for b, links in meshes.items() for k, m in links})

    def _link_poses(self, m: _MovingBody, base_pose: tuple) -> list[tuple[np.ndarray, np.ndarray]]:
        """(R, p) of each of the body's links in the world, the base's from `base_pose` (pos, quat)."""
        child = [k for k in m.links if k >= 0]
        states = pb.getLinkStates(m.body, child, computeForwardKinematics=1, physicsClientId=self.client) if child else []
        by_link = {k: (s[0], s[1]) for k, s in zip(child, states)}
        by_link[-1] = base_pose
        return [(np.reshape(pb.getMatrixFromQuaternion(by_link[k][1]), (3, 3)), np.array(by_link[k][0])) for k in m.links]

    def cast(self, origin_w: np.ndarray, dirs_w: np.ndarray, near_m: float, far_m: float,
             surface: bool = False) -> RayHits:
        """As `RayCaster.cast`; `surface` also gives each hit's triangle and barycentric coordinates."""
        n = len(dirs_w)
        origin = np.asarray(origin_w, float)
        if self._static is None:
            return self._cast_moving(origin, dirs_w, near_m, far_m, surface, *self._no_hits(n, surface))
        d32 = dirs_w.astype(np.float32)
        dist, prim, bary = self._static.cast(d32 * np.float32(near_m) + origin.astype(np.float32), d32,
                                             np.full(n, far_m - near_m, np.float32), surface)
        return self._cast_moving(origin, dirs_w, near_m, far_m, surface, dist, prim, bary)

    def cast_pinhole(self, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int, dirs_w: np.ndarray,
                     near_m: float, far_m: float, surface: bool = False) -> RayHits:
        """As `cast` for one ray per pixel of a pinhole camera (`dirs_w`, row-major, through the pixels that
        `K` maps them to): the static scene by walking each triangle's screen footprint in the C++ core,
        which finds the same first hits (every face counts, as in `from_visual_shapes`); the moving bodies
        as in `cast`."""
        if self._static is None:
            return self.cast(T_world_cam[:3, 3], dirs_w, near_m, far_m, surface)
        if self._static.pass_back_faces:
            raise ValueError("EmbreeCaster.cast_pinhole: expected a caster whose every face counts "
                             "(from_visual_shapes), got one that passes back faces")
        range_m, prim, u, v = _core.cast_pinhole(
            self._static_tris, np.ascontiguousarray(T_world_cam[:3, :3], float), np.array(T_world_cam[:3, 3], float),
            float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), width, height, near_m, far_m)
        return self._cast_moving(np.asarray(T_world_cam[:3, 3], float), dirs_w, near_m, far_m, surface,
                                 range_m - near_m, prim, (u, v) if surface else None)

    @staticmethod
    def _no_hits(n: int, surface: bool) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        return (np.full(n, np.inf, np.float32), np.full(n, -1, np.int64),
                (np.zeros(n, np.float32), np.zeros(n, np.float32)) if surface else None)

    def _cast_moving(self, origin: np.ndarray, dirs_w: np.ndarray, near_m: float, far_m: float, surface: bool,
                     dist: np.ndarray, prim: np.ndarray, bary: tuple[np.ndarray, np.ndarray] | None) -> RayHits:
        """The static scene's hits (`dist` from each ray's start at `near_m`, inf: none; triangle `prim`, -1:
        none; `bary`) with the moving bodies' nearer hits put in."""
        n = len(dirs_w)
        if self._static is not None:
            s = self._static
            # np.take: a row gather several times faster than fancy indexing on small arrays, and on a
            # 1-D table ten times faster with pointer-sized indices than with Embree's int32.
            prim = prim.astype(np.intp)
            body, link, normal = s.body.take(prim), s.link.take(prim), s.normal.take(prim, axis=0)
        else:
            body, link, normal = np.full(n, -1), np.full(n, -1), np.zeros((n, 3))
        tri = prim if surface else None
        for m in self._moving:
            if m.body in self.hidden:
                continue
            base_pose = pb.getBasePositionAndOrientation(m.body, physicsClientId=self.client)
            c, r = m.body_sphere
            w = _rotate(base_pose[1], c) + base_pose[0] - origin
            d_c = math.sqrt(w @ w)
            # Skip a body out of the rays' way, or hidden: every ray toward it stops short of its sphere.
            if d_c > r:
                cos_ray = dirs_w @ (w / d_c)
                cos_r = math.sqrt(1.0 - (r / d_c) ** 2)
                if cos_ray.max() < cos_r:
                    continue
                near = np.flatnonzero(cos_ray >= cos_r)
                if dist.take(near).max() + near_m < d_c - r:
                    continue
            else:
                near = np.arange(n)
            poses = self._link_poses(m, base_pose)
            R_all = np.array([R for R, _ in poses])
            p_all = np.array([p for _, p in poses])
            u, cos_r = _cos_within(origin, np.einsum("kij,kj->ki", R_all, m.centres) + p_all, m.radii_m)
            toward = dirs_w.take(near, axis=0) @ u.T >= cos_r  # (near, links)
            for j, (k, scene, (R, p)) in enumerate(zip(m.links, m.scenes, poses)):
                idx = near[toward[:, j]]
                if len(idx) == 0:
                    continue
                d_l = dirs_w.take(idx, axis=0) @ R
                o_l = (origin - p) @ R
                d_hit, prim_l, bary_l = scene.cast((o_l + d_l * near_m).astype(np.float32), d_l.astype(np.float32),
                                                   np.minimum(dist.take(idx), far_m - near_m).astype(np.float32), surface)
                better = d_hit < dist.take(idx)
                i = idx[better]
                dist[i], body[i], link[i] = d_hit[better], m.body, k
                normal[i] = scene.normal.take(prim_l[better], axis=0) @ R.T
                if surface:
                    p_b, u_b, v_b = prim_l[better], bary_l[0][better], bary_l[1][better]
                    tri[i], bary[0][i], bary[1][i] = p_b + scene.first_id, u_b, v_b
                    if scene.vertex_normals is not None:  # the renderer's interpolated normal
                        vn = scene.vertex_normals.take(p_b, axis=0)
                        n_l = vn[:, 0] * (1.0 - u_b - v_b)[:, None] + vn[:, 1] * u_b[:, None] + vn[:, 2] * v_b[:, None]
                        normal[i] = (n_l / np.linalg.norm(n_l, axis=1, keepdims=True)) @ R.T
        return RayHits(np.add(dist, near_m, dtype=np.float64), body, link, normal, tri, bary)
