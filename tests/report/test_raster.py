"""The numpy z-buffer rasteriser: coverage, depth order, culling, shading, marker discs."""

from __future__ import annotations

import numpy as np

from pipeline.app.report.raster import Mesh, Points, look_view, render

RED, BLUE, GREEN = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)


def square(centre_z: float, half: float = 0.5, facing_camera: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned square in the plane z = centre_z; counter-clockwise seen from +Z when facing."""
    v = np.array([[-half, -half, centre_z], [half, -half, centre_z], [half, half, centre_z], [-half, half, centre_z]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, (f if facing_camera else f[:, ::-1])


def front_view(width: int = 64, height: int = 64):
    """Camera on +Z looking along -Z, 1 m across 32 px."""
    return look_view(np.array([0.0, 0.0, -1.0]), np.zeros(3), 32.0, width, height)


def test_square_covers_its_projected_area():
    """Fill exactly the pixels inside a projected square, leave the rest background."""
    v, f = square(0.0)
    image = render(front_view(), [Mesh(v, f, RED)], supersample=1, background=(0, 0, 0))
    covered = image.sum(axis=2) > 0
    assert covered.sum() == 32 * 32
    assert covered[16:48, 16:48].all() and not covered[:16].any()


def test_nearer_surface_wins():
    """Show the nearer of two overlapping squares whichever is drawn first."""
    near, f = square(0.5, half=0.25)
    far, _ = square(-0.5)
    for meshes in ([Mesh(far, f, BLUE), Mesh(near, f, RED)], [Mesh(near, f, RED), Mesh(far, f, BLUE)]):
        image = render(front_view(), meshes, supersample=1, background=(0, 0, 0))
        centre, edge = image[32, 32], image[20, 20]
        assert centre[0] > 0 and centre[2] == 0, "the near red square is in front"
        assert edge[2] > 0 and edge[0] == 0, "the far blue square shows around it"


def test_back_faces_are_culled_unless_two_sided():
    """Cull a closed mesh's faces seen from behind; draw them on a two-sided mesh."""
    v, f = square(0.0, facing_camera=False)
    view = front_view()
    culled = render(view, [Mesh(v, f, RED)], supersample=1, background=(0, 0, 0))
    shown = render(view, [Mesh(v, f, RED, two_sided=True)], supersample=1, background=(0, 0, 0))
    assert culled.sum() == 0
    assert (shown.sum(axis=2) > 0).sum() == 32 * 32


def test_lambert_shading_darkens_oblique_faces():
    """Shade a face turned away from the light darker than one facing it."""
    v, f = square(0.0)
    view = front_view()
    facing = render(view, [Mesh(v, f, (1, 1, 1))], supersample=1)[32, 32].astype(int)
    tilt = np.radians(75)
    rot = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]])
    oblique = render(view, [Mesh(v @ rot.T, f, (1, 1, 1))], supersample=1)[32, 32].astype(int)
    assert facing.sum() > oblique.sum() > 0


def test_markers_show_in_front_and_hide_behind_surfaces():
    """Draw a disc for a marker in front of a surface and none for one well behind it."""
    v, f = square(0.0)
    view = front_view()
    front = render(view, [Mesh(v, f, BLUE)], [Points(np.array([[0.0, 0.0, 0.05]]), RED, radius_px=3)], supersample=1)
    behind = render(view, [Mesh(v, f, BLUE)], [Points(np.array([[0.0, 0.0, -0.3]]), RED, radius_px=3)], supersample=1)
    assert front[32, 32, 0] > 200 and front[32, 32, 2] < 50
    assert behind[32, 32, 2] > behind[32, 32, 0]


def test_supersampling_antialiases_edges():
    """Blend edge pixels with 2x supersampling (partial coverage gives intermediate values)."""
    tri = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [-0.5, 0.5, 0.0]])
    image = render(front_view(), [Mesh(tri, np.array([[0, 1, 2]]), (1, 1, 1))], supersample=2, background=(0, 0, 0))
    grey = image[..., 0]
    assert ((grey > 0) & (grey < grey.max())).sum() > 20


def test_large_and_offscreen_triangles():
    """Clip triangles larger than the image and skip ones entirely outside it."""
    big, f = square(0.0, half=10.0)
    away = square(0.0)[0] + np.array([50.0, 0.0, 0.0])
    image = render(front_view(), [Mesh(big, f, RED), Mesh(away, f, BLUE)], supersample=1, background=(0, 0, 0))
    assert (image[..., 0] > 0).all() and image[..., 2].max() == 0


def test_huge_triangles_are_banded_with_the_same_result(monkeypatch):
    """Rasterise a triangle bigger than one batch in bands of rows, pixel for pixel the same."""
    from pipeline.app.report import raster

    tri = np.array([[-0.9, -0.8, 0.0], [0.95, -0.7, 0.1], [0.1, 0.9, -0.1]])
    mesh = [Mesh(tri, np.array([[0, 1, 2]]), (0.9, 0.5, 0.2))]
    whole = render(front_view(), mesh, supersample=1)
    monkeypatch.setattr(raster, "_MAX_CANDIDATES", 100)
    banded = render(front_view(), mesh, supersample=1)
    assert np.array_equal(whole, banded) and (whole[..., 2] < 100).sum() > 500
