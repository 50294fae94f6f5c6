"""Colour by rays: `RayShader` shades Embree camera hits as PyBullet's tiny renderer shades its pixels
(its default light, no shadows), from the world meshes' atlas UVs and the bodies' URDF colours.
"""

from __future__ import annotations

import numpy as np

from msotq.errors import DataError
from msotq.sim.raycast import EmbreeCaster, RayHits, link_visual_mesh

# The tiny renderer's defaults with z up and no light given: direction toward the light, and the
# ambient, diffuse and specular coefficients; its specular term is max(reflected light's world z, 0)^2.
TINY_LIGHT_DIR_W = np.array([-50.0, 30.0, 100.0]) / np.linalg.norm([-50.0, 30.0, 100.0])
TINY_AMBIENT, TINY_DIFFUSE, TINY_SPECULAR = 0.6, 0.35, 0.05
TINY_SPECULAR_EXPONENT = 2.0
BACKGROUND_RGB = 255  # the renderer's clear colour, white


def light_factor(normal_w: np.ndarray, light_dir_w: np.ndarray = TINY_LIGHT_DIR_W) -> np.ndarray:
    """Per unit normal (N, 3): ambient + diffuse * max(n.l, 0) + specular * max(r_z, 0)^2, r = 2(n.l)n - l."""
    n_dot_l = normal_w @ light_dir_w
    r_z = 2.0 * n_dot_l * normal_w[:, 2] - light_dir_w[2]
    return (TINY_AMBIENT + TINY_DIFFUSE * np.maximum(n_dot_l, 0.0)
            + TINY_SPECULAR * np.maximum(r_z, 0.0) ** TINY_SPECULAR_EXPONENT).astype(np.float32)


class RayShader:
    """Per triangle of an `EmbreeCaster` (its `spans` numbering): a colour (255 x RGBA, as the renderer's
    8-bit texel times the material colour) or its corners' atlas texel coordinates (nearest texel, V up),
    and the light factor of its normal where it is static (moving links' from the hit normal)."""

    def __init__(self, n_triangles: int, atlas_rgb: np.ndarray | None) -> None:
        self.rgb = np.full((n_triangles + 1, 3), BACKGROUND_RGB, np.uint8)  # the last row: no hit
        self.texel = np.zeros((n_triangles + 1, 6), np.float32)  # x0, x1 - x0, x2 - x0, then y, in texels
        self.textured = np.zeros(n_triangles + 1, bool)
        self.light = np.ones(n_triangles + 1, np.float32)
        self.moving = np.zeros(n_triangles + 1, bool)
        self.atlas = atlas_rgb

    @staticmethod
    def from_caster(client: int, caster: EmbreeCaster, meshes: dict[int, tuple[np.ndarray, np.ndarray]],
                    atlas_rgb: np.ndarray | None) -> "RayShader":
        """`meshes`: per static mesh body, its world triangles (T, 3, 3) and UVs (T, 3, 2) on `atlas_rgb`;
        every other shape takes its links' visual colours (numbered as `link_visual_mesh` gives them)."""
        shader = RayShader(sum(s[3] for s in caster.spans), atlas_rgb)
        for body, link, first, count in caster.spans:
            span = slice(first, first + count)
            if body not in meshes:
                _, rgba, _ = link_visual_mesh(client, body, link)
                if len(rgba) != count:
                    raise ValueError(f"RayShader: body {body} link {link} has {count} triangles and {len(rgba)} colours")
                shader.rgb[span] = np.floor(255.0 * rgba[:, :3])
                shader.moving[span] = True
                continue
            tris, uv = meshes[body]
            if len(uv) != count:
                raise ValueError(f"RayShader: mesh {body} has {count} triangles and {len(uv)} UV rows")
            n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            shader.light[span] = light_factor(n / np.linalg.norm(n, axis=1, keepdims=True))
            if atlas_rgb is not None:
                px = uv * np.array(atlas_rgb.shape[1::-1], float)  # (u W, v H)
                shader.texel[span] = np.concatenate([px[:, 0], px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]], axis=1)[
                    :, [0, 2, 4, 1, 3, 5]]
                shader.textured[span] = True
        return shader

    def shade(self, hits: RayHits, keep: np.ndarray | None = None) -> np.ndarray:
        """RGB (N, 3) uint8 of `hits` (cast with `surface=True`); background where missed or not `keep`."""
        # Triangle -1 (no hit, or not kept) takes each table's last row: the background's.
        tri = (hits.triangle if keep is None else np.where(keep, hits.triangle, -1)).astype(np.intp, copy=False)
        base = self.rgb.take(tri, axis=0)
        tex = np.flatnonzero(self.textured.take(tri))
        if len(tex):
            t = self.texel.take(tri[tex], axis=0)
            b1, b2 = hits.bary[0][tex], hits.bary[1][tex]
            h, w = self.atlas.shape[:2]
            col = np.clip((t[:, 0] + b1 * t[:, 1] + b2 * t[:, 2]).astype(np.int32), 0, w - 1)
            row = np.clip(h - 1 - (t[:, 3] + b1 * t[:, 4] + b2 * t[:, 5]).astype(np.int32), 0, h - 1)
            base[tex] = self.atlas.reshape(-1, 3).take(row * w + col, axis=0)
        k = self.light.take(tri)
        mov = np.flatnonzero(self.moving.take(tri))
        if len(mov):
            k[mov] = light_factor(hits.normal_w.take(mov, axis=0))
        # The renderer truncates to 8 bits; the factor is at most 1, so no channel passes 255.
        return (base * k[:, None]).astype(np.uint8)


def atlas_rgb(path: object) -> np.ndarray:
    """The atlas image as RGB (H, W, 3) uint8, rows top first, as the renderer loads it."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: cannot read it as an image (expected the world's texture atlas PNG)")
    return np.ascontiguousarray(img[..., ::-1])
