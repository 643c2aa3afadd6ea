"""Built-in garments: clean manifold meshes with the expected boundary loops and size."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from stages.simulate import build_builtin_garment
from stages.simulate import mesh as meshops



def _loops_by_place(garment):
    loops = meshops.boundary_loops(garment.faces)
    centres = np.array([garment.vertices[loop].mean(0) for loop in loops])
    return loops, centres


def test_tshirt_is_a_manifold_with_neck_hem_and_sleeve_loops(small_tshirt, body_model):
    """Check the T-shirt: manifold, four boundary loops at neck (top), hem (bottom), sleeves (sides)."""
    g = small_tshirt
    assert meshops.manifold_problems(g.vertices, g.faces) == []
    assert len(np.unique(meshops.connected_components(g.faces, g.vertex_count))) == 1
    loops, centres = _loops_by_place(g)
    assert len(loops) == 4
    joints = body_model.rest_joints()
    neck = centres[np.argmax(centres[:, 1])]
    hem = centres[np.argmin(centres[:, 1])]
    assert abs(neck[0]) < 0.02 and neck[1] > joints[16, 1]  # above the shoulders
    assert abs(hem[0]) < 0.02 and hem[1] < joints[3, 1]  # below the lower spine
    sides = sorted(centres[:, 0])
    assert sides[0] < -joints[16, 0] and sides[-1] > joints[16, 0]  # sleeve ends beyond the shoulders
    assert sides[-1] < joints[18, 0]  # a T-shirt's sleeve ends before the elbow


def test_tshirt_vertex_count_and_even_triangles(small_tshirt, body_model, small_vertices):
    """Check the vertex count lands within 10 % of the request and edges are even."""
    assert abs(small_tshirt.vertex_count - small_vertices) <= 0.1 * small_vertices
    g = build_builtin_garment("tshirt", body_model, vertex_count=1800, remesh_iterations=4)
    assert abs(g.vertex_count - 1800) <= 180
    e = meshops.unique_edges(g.faces)
    lengths = np.linalg.norm(g.vertices[e[:, 0]] - g.vertices[e[:, 1]], axis=1)
    assert lengths.std() / lengths.mean() < 0.25
    assert lengths.min() > 0.3 * lengths.mean()


def test_tshirt_starts_outside_the_collision_body(small_tshirt, body_model):
    """Check every generated vertex starts clear of the 1 cm-inflated body plus the cloth thickness."""
    from stages.simulate.motion import BodySkinner
    from warp_kernels.collision import BodyCollider, signed_distance
    import warp as wp

    skinner = BodySkinner(body_model, np.zeros(10), 0.01)
    collider = BodyCollider(skinner.rest, skinner.faces)
    d = signed_distance(collider, wp.array(small_tshirt.vertices.astype(np.float32), dtype=wp.vec3), 0.1)
    assert d.min() > 0.003


@pytest.mark.parametrize("name", ["longsleeve", "tanktop"])
def test_other_builtins_have_four_loops(name, body_model):
    """Check the long-sleeve shirt and tank top: manifold, four loops, cuffs near the wrists."""
    g = build_builtin_garment(name, body_model, vertex_count=600, remesh_iterations=4)
    assert meshops.manifold_problems(g.vertices, g.faces) == []
    loops, centres = _loops_by_place(g)
    assert len(loops) == 4
    joints = body_model.rest_joints()
    reach = np.abs(centres[:, 0]).max()
    if name == "longsleeve":
        assert reach > joints[18, 0]  # past the elbow
        assert reach < joints[20, 0] + 0.03  # ends at the wrist
    else:
        assert reach < joints[16, 0] + 0.05  # armholes at the shoulders


def test_unknown_garment_is_an_input_error(body_model):
    """Reject an unknown built-in name, naming the valid ones."""
    with pytest.raises(InputError, match="tshirt"):
        build_builtin_garment("poncho", body_model)


def test_cut_mesh_keeps_the_negative_side_exactly():
    """Cut a flat grid along a line: kept part has its boundary exactly on the cut."""
    n = 6
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], 1)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            f += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    f = np.array(f)
    out_v, out_f = meshops.cut_mesh(v, f, v[:, 0] - 0.55)
    assert out_v[:, 0].max() == pytest.approx(0.55)
    assert meshops.manifold_problems(out_v, out_f) == []
    assert meshops.triangle_areas(out_v, out_f).sum() == pytest.approx(0.55)


def test_built_garments_are_cached_on_disk_and_reused(tmp_path, body_model, monkeypatch):
    """Build once into a cache folder, then read it back: same mesh, no rebuild; new key or a damaged file rebuilds."""
    from stages.simulate import garments

    calls = []
    generate = garments._generate

    def counting(*args, **kwargs):
        calls.append(kwargs["vertex_count"])
        return generate(*args, **kwargs)

    monkeypatch.setattr(garments, "_generate", counting)
    cache = tmp_path / "garments"
    first = build_builtin_garment("tshirt", body_model, vertex_count=300, remesh_iterations=3, cache_dir=cache)
    files = list(cache.glob("*.npz"))
    assert calls == [300] and len(files) == 1 and files[0].name.startswith("tshirt-300-")
    assert not list(cache.glob("*.tmp"))  # written atomically: nothing left behind
    betas = np.zeros(10)
    betas[0] = 2e-5  # rounds to the mean shape: the same key
    again = build_builtin_garment("tshirt", body_model, betas, vertex_count=300, remesh_iterations=3, cache_dir=cache)
    assert calls == [300]
    np.testing.assert_array_equal(again.vertices, first.vertices)
    np.testing.assert_array_equal(again.faces, first.faces)
    build_builtin_garment("tshirt", body_model, vertex_count=320, remesh_iterations=3, cache_dir=cache)
    assert calls == [300, 320] and len(list(cache.glob("*.npz"))) == 2
    files[0].write_bytes(files[0].read_bytes()[:100])  # a crashed writer's half file
    rebuilt = build_builtin_garment("tshirt", body_model, vertex_count=300, remesh_iterations=3, cache_dir=cache)
    assert calls == [300, 320, 300]
    np.testing.assert_array_equal(rebuilt.faces, first.faces)


def test_cache_key_changes_with_shape_model_and_options(body_model):
    """Key a cached garment on rounded betas, the body model's arrays and every build option."""
    import dataclasses

    from stages.simulate.garment_cache import garment_cache_key

    base = dict(vertex_count=4000, ease=0.02, clearance=0.015, remesh_iterations=6)
    key = garment_cache_key("tshirt", body_model, None, **base)
    assert key == garment_cache_key("tshirt", body_model, np.zeros(10), **base)
    assert key == garment_cache_key("tshirt", body_model, np.full(10, 1e-4), **base)
    assert key != garment_cache_key("tshirt", body_model, np.full(10, 0.01), **base)
    assert key != garment_cache_key("tanktop", body_model, None, **base)
    assert key != garment_cache_key("tshirt", body_model, None, **(base | {"ease": 0.025}))
    other = dataclasses.replace(body_model, v_template=body_model.v_template * 1.01)
    assert key != garment_cache_key("tshirt", other, None, **base)
