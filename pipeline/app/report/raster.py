"""A small CPU z-buffer rasteriser in numpy: shaded triangle meshes and marker discs, no display.

Orthographic views only (what a mocap check wants: no perspective distortion of lengths). Every
triangle is rasterised at once, vectorised over the pixels of its bounding box: triangles are
bucketed by bounding-box size, each bucket tests a fixed (s, s) grid of pixel centres with edge
functions, and the nearest fragment per pixel wins (a sort, not a Python loop). Shading is flat
Lambert per face with an ambient term. Rendering at `supersample` times the size and shrinking
with a box filter gives anti-aliased edges.

Conventions: world coordinates in metres, Y-up; image row 0 at the top; colours as RGB floats in
[0, 1] until `to_uint8`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = ["View", "Mesh", "Points", "render", "look_view"]

_UP = np.array([0.0, 1.0, 0.0])
_MAX_CANDIDATES = 2_000_000
"""Most candidate pixels tested in one vectorised batch (bounds the temporary memory)."""
_GRID_STEPS = np.array([1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512,
                        768, 1024, 1536, 2048, 3072, 4096, 6144, 8192, 1 << 14, 1 << 15, 1 << 16])
"""Bounding-box sizes [px] the rasteriser rounds up to (a triangle is clipped to the image first)."""


@dataclass(frozen=True)
class View:
    """An orthographic camera.

    Attributes:
        forward: unit viewing direction (into the scene), (3,).
        right: unit image x axis in world space, (3,).
        up: unit image y axis in world space, (3,).
        centre: world point at the image centre [m], (3,).
        pixels_per_metre: image scale [px / m].
        width, height: image size [px].
    """

    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    centre: np.ndarray
    pixels_per_metre: float
    width: int
    height: int

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) [m] -> (..., 3): pixel x, pixel y (row, downwards), depth [m]."""
        d = np.asarray(points, dtype=np.float64) - self.centre
        x = self.width / 2.0 + (d @ self.right) * self.pixels_per_metre
        y = self.height / 2.0 - (d @ self.up) * self.pixels_per_metre
        return np.stack([x, y, d @ self.forward], axis=-1)

    def scaled(self, factor: int) -> "View":
        """The same view at `factor` times the resolution."""
        return View(self.forward, self.right, self.up, self.centre, self.pixels_per_metre * factor,
                    self.width * factor, self.height * factor)


def look_view(forward: np.ndarray, centre: np.ndarray, pixels_per_metre: float, width: int, height: int) -> View:
    """A view looking along `forward` (made horizontal), Y up in the image."""
    f = np.asarray(forward, dtype=np.float64).copy()
    f[1] = 0.0
    norm = np.linalg.norm(f)
    f = np.array([0.0, 0.0, -1.0]) if norm < 1e-9 else f / norm
    right = np.cross(f, _UP)
    right /= np.linalg.norm(right)
    return View(f, right, _UP.copy(), np.asarray(centre, dtype=np.float64), float(pixels_per_metre), int(width), int(height))


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh to draw.

    Attributes:
        vertices: (V, 3) positions [m].
        faces: (F, 3) vertex ids, counter-clockwise seen from outside.
        colour: (3,) RGB in [0, 1].
        two_sided: False culls faces seen from behind (closed meshes); True shades both sides
            (open meshes such as garments).
    """

    vertices: np.ndarray
    faces: np.ndarray
    colour: Sequence[float]
    two_sided: bool = False


@dataclass(frozen=True)
class Points:
    """Markers drawn as discs with a dark outline, depth-tested against the meshes.

    Attributes:
        positions: (N, 3) [m]; rows with a non-finite coordinate are skipped.
        colour: (3,) RGB in [0, 1].
        radius_px: disc radius in output pixels.
        depth_bias: how far [m] behind the nearest surface a point may be and still show
            (markers sit on the skin; a small bias keeps them from being hidden by it).
    """

    positions: np.ndarray
    colour: Sequence[float]
    radius_px: float = 2.5
    depth_bias: float = 0.03


@dataclass
class _Fragments:
    pixel: list[np.ndarray] = field(default_factory=list)
    depth: list[np.ndarray] = field(default_factory=list)
    face: list[np.ndarray] = field(default_factory=list)


def _face_colours(view: View, mesh: Mesh, tri_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat Lambert colour per face and which faces to keep (front-facing or two-sided)."""
    normal = np.cross(tri_world[:, 1] - tri_world[:, 0], tri_world[:, 2] - tri_world[:, 0])
    length = np.linalg.norm(normal, axis=1)
    keep = length > 1e-14
    normal = normal / np.maximum(length, 1e-14)[:, None]
    facing = normal @ view.forward  # < 0: the face looks at the camera
    if mesh.two_sided:
        normal = np.where((facing > 0)[:, None], -normal, normal)
    else:
        keep &= facing < 0
    key = -0.45 * view.right + 0.55 * view.up - 0.70 * view.forward
    fill = 0.60 * view.right + 0.10 * view.up - 0.80 * view.forward
    key /= np.linalg.norm(key)
    fill /= np.linalg.norm(fill)
    light = 0.22 + 0.68 * np.clip(normal @ key, 0.0, None) + 0.18 * np.clip(normal @ fill, 0.0, None)
    colour = np.clip(np.asarray(mesh.colour, dtype=np.float64)[None, :] * light[:, None], 0.0, 1.0)
    return colour, keep


def _rasterise(tri: np.ndarray, width: int, height: int, out: _Fragments, face_offset: int) -> None:
    """Fragments of projected triangles `tri` (T, 3, 3): pixel x, y, depth per corner."""
    corners = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    lo = np.floor(np.minimum(np.minimum(corners[0], corners[1]), corners[2]) - 0.5).astype(np.int64)
    hi = np.ceil(np.maximum(np.maximum(corners[0], corners[1]), corners[2]) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    extent = hi - lo + 1  # (T, 2) bounding-box width and height [px]
    ids_all = np.nonzero((extent > 0).all(axis=1))[0]
    if ids_all.size == 0:
        return
    # Bucket by bounding-box width and height, each rounded up to a step of _GRID_STEPS, so a
    # bucket tests a fixed (h, w) grid of pixel centres with little waste.
    steps = np.searchsorted(_GRID_STEPS, extent[ids_all])
    if (steps >= _GRID_STEPS.size).any():
        raise ValueError("a triangle's bounding box is larger than the largest grid step")
    keys = steps[:, 0] * _GRID_STEPS.size + steps[:, 1]
    for key in np.unique(keys):
        gw, gh = int(_GRID_STEPS[key // _GRID_STEPS.size]), int(_GRID_STEPS[key % _GRID_STEPS.size])
        ids = ids_all[keys == key]
        if gw * gh > _MAX_CANDIDATES:  # a huge triangle: a band of rows at a time
            band = max(1, _MAX_CANDIDATES // gw)
            for i in ids:
                for top in range(int(lo[i, 1]), int(hi[i, 1]) + 1, band):
                    bottom = min(top + band - 1, int(hi[i, 1]))
                    _rasterise_grid(tri[i:i + 1], np.array([i]), np.array([[lo[i, 0], top]]),
                                    np.array([[hi[i, 0], bottom]]), gw, bottom - top + 1, width, out, face_offset)
            continue
        per_batch = max(1, _MAX_CANDIDATES // (gw * gh))
        for start in range(0, ids.size, per_batch):
            chunk = ids[start:start + per_batch]
            _rasterise_grid(tri[chunk], chunk, lo[chunk], hi[chunk], gw, gh, width, out, face_offset)


def _rasterise_grid(t, face_ids, lo, hi, gw, gh, width, out: _Fragments, face_offset: int) -> None:
    """Fragments of triangles `t` (n, 3, 3) testing a (gh, gw) grid of pixels from each box's
    corner `lo` (n, 2), within its box's last pixel `hi` (n, 2); `face_ids` (n,) name them."""
    px = lo[:, 0][:, None, None] + np.arange(gw)[None, None, :]
    py = lo[:, 1][:, None, None] + np.arange(gh)[None, :, None]
    cx = px + 0.5
    cy = py + 0.5
    x0, y0 = t[:, 0, 0][:, None, None], t[:, 0, 1][:, None, None]
    x1, y1 = t[:, 1, 0][:, None, None], t[:, 1, 1][:, None, None]
    x2, y2 = t[:, 2, 0][:, None, None], t[:, 2, 1][:, None, None]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    sign = np.where(area < 0, -1.0, 1.0)
    # Edge functions, signed so that inside is >= 0 whatever the winding on screen.
    w0 = sign * ((x2 - x1) * (cy - y1) - (y2 - y1) * (cx - x1))
    w1 = sign * ((x0 - x2) * (cy - y2) - (y0 - y2) * (cx - x2))
    w2 = np.abs(area) - w0 - w1
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (area != 0)
    inside &= (px <= hi[:, 0][:, None, None]) & (py <= hi[:, 1][:, None, None])
    tri_id, gy, gx = np.nonzero(inside)
    if tri_id.size == 0:
        return
    a = np.abs(area[tri_id, 0, 0])
    depth = (w0[tri_id, gy, gx] * t[tri_id, 0, 2] + w1[tri_id, gy, gx] * t[tri_id, 1, 2]
             + w2[tri_id, gy, gx] * t[tri_id, 2, 2]) / a
    pix = py[tri_id, gy, 0] * width + px[tri_id, 0, gx]
    out.pixel.append(pix)
    out.depth.append(depth)
    out.face.append(face_ids[tri_id] + face_offset)


def _resolve(fragments: _Fragments, pixel_count: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest fragment per pixel: (pixel_count,) depth buffer (inf = empty) and face id (-1)."""
    zbuf = np.full(pixel_count, np.inf)
    face = np.full(pixel_count, -1, dtype=np.int64)
    if not fragments.pixel:
        return zbuf, face
    pix = np.concatenate(fragments.pixel)
    depth = np.concatenate(fragments.depth)
    ids = np.concatenate(fragments.face)
    order = np.lexsort((depth, pix))
    pix, depth, ids = pix[order], depth[order], ids[order]
    first = np.ones(pix.size, dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    zbuf[pix[first]] = depth[first]
    face[pix[first]] = ids[first]
    return zbuf, face


def _draw_points(image: np.ndarray, zbuf: np.ndarray, view: View, points: Points, scale: int) -> None:
    pos = np.asarray(points.positions, dtype=np.float64).reshape(-1, 3)
    pos = pos[np.isfinite(pos).all(axis=1)]
    if pos.size == 0:
        return
    height, width = image.shape[:2]
    p = view.project(pos)
    radius = max(points.radius_px * scale, 1.0)
    r = int(np.ceil(radius))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    dist = np.hypot(dx, dy).reshape(-1)
    keep = dist <= radius
    dx, dy, dist = dx.reshape(-1)[keep], dy.reshape(-1)[keep], dist[keep]
    # Far points first so nearer ones overdraw them.
    for k in np.argsort(-p[:, 2]):
        cx, cy, depth = p[k]
        x = np.floor(cx).astype(np.int64) + dx
        y = np.floor(cy).astype(np.int64) + dy
        ok = (x >= 0) & (x < width) & (y >= 0) & (y < height)
        if not ok.any():
            continue
        x, y, d = x[ok], y[ok], dist[ok]
        pix = y * width + x
        shown = depth - points.depth_bias <= zbuf[pix]
        if not shown.any():
            continue
        colour = np.where((d > radius - 1.0 * scale)[:, None], 0.15, 1.0) * np.asarray(points.colour)
        image.reshape(-1, 3)[pix[shown]] = colour[shown]


def render(
    view: View,
    meshes: Sequence[Mesh] = (),
    points: Sequence[Points] = (),
    *,
    background: Sequence[float] = (0.96, 0.96, 0.95),
    floor_height: float | None = None,
    supersample: int = 2,
) -> np.ndarray:
    """Draw meshes (z-buffered, flat Lambert) then marker discs; return an (H, W, 3) uint8 image.

    Args:
        floor_height: draw the floor line at this world height [m] (None: no floor).
        supersample: render at this factor and box-filter down (1 = no anti-aliasing).
    """
    scale = max(1, int(supersample))
    big = view.scaled(scale)
    width, height = big.width, big.height
    fragments = _Fragments()
    colours = []
    offset = 0
    for mesh in meshes:
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        if faces.size == 0:
            continue
        tri_world = vertices[faces]
        colour, keep = _face_colours(big, mesh, tri_world)
        keep &= np.isfinite(tri_world).all(axis=(1, 2))
        tri = big.project(tri_world[keep])
        colours.append(colour[keep])
        _rasterise(tri, width, height, fragments, offset)
        offset += int(keep.sum())
    zbuf, face = _resolve(fragments, width * height)

    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    bg = np.asarray(background, dtype=np.float64)
    image = np.broadcast_to(bg * (1.0 - 0.06 * rows), (height, width, 3)).copy()
    if floor_height is not None:
        y = big.project(np.array([view.centre[0], floor_height, view.centre[2]]))[1]
        row = int(round(y))
        if 0 <= row < height:
            image[row:, :] *= 0.93
            image[max(row - scale, 0):row + scale] = 0.62
    if colours:
        all_colours = np.concatenate(colours)
        hit = face >= 0
        image.reshape(-1, 3)[hit] = all_colours[face[hit]]
    for p in points:
        _draw_points(image, zbuf, big, p, scale)
    if scale > 1:  # box filter: the mean of each scale x scale block
        image = sum(image[i::scale, j::scale] for i in range(scale) for j in range(scale)) / (scale * scale)
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
