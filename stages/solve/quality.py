"""Is the solved body right? Checks that a low marker residual cannot hide, read from the layers.

A residual only says that the fitted markers follow the observed ones; their spots may wander over
the surface and the body may be the wrong size. These measures use the body layer and the markers
layer alone (what a user opens), posing the body model at a sample of the frames:

- `skin_median_mm` / `skin_p95_mm`: every observed marker's distance from the skin (the nearest
  point of the posed mesh), less the part of its layout standoff above the 9.5 mm of a marker on
  its base (CMU's wrist bars sit 39 mm out: they count from their own standoff). A right body
  puts a marker base on the skin: ~9.5 mm.
- `floor_p05_mm`: the body's lowest point relative to the floor (y = 0, or where the foot markers
  show it lower: `floor.floor_height`), 5th percentile over the frames (negative = in the floor).
- `spot_max_mm`: per marker the median distance of its fitted position to its layout spot (the
  centre vertex of its patch, posed, pushed out by the layout standoff), the largest over the
  markers (`spot_mm` has each marker's).
- `shake_median` / `shake_p99`: the fitted markers' frame-to-frame second difference over the
  observed markers', median and 99th percentile (<= 1: the fit shakes no more than the data).
- `knee_centre_mm`: how far the subject's knee turns from the body's knee joint (`knee_centre`:
  the centre of the shank markers' circle seen from the solved thigh), the larger side; None
  where the knees bend too little to tell.

The markers the solve left out as bad (`excluded_markers`: on another limb, or another vendor's
meaning of the label) are left out of the skin and spot measures too: they sit where no spot of
their patch is, so they say where the marker was put, not whether the body is right (qualisys.c3d's
LFHD, 55 mm out, was a third of its skin p95 tail).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

__all__ = ["body_check_phrases", "body_checks", "body_quality", "layer_quality", "skin_distances", "solved_quality", "vertex_faces"]

BASE_STANDOFF = 0.0095
"""Distance of a marker centre from the skin when it sits on its base [m]."""


def vertex_faces(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(V, K) the faces around each vertex, padded with -1 (a mesh's topology: build it once)."""
    order = np.argsort(faces.ravel(), kind="stable")
    vertex_of = faces.ravel()[order]
    starts = np.searchsorted(vertex_of, np.arange(vertex_count))
    counts = np.diff(np.append(starts, vertex_of.size))
    table = np.full((vertex_count, int(counts.max())), -1, dtype=np.int64)
    table[vertex_of, np.arange(vertex_of.size) - starts[vertex_of]] = order // 3
    return table


def skin_distances(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, candidates: int = 8,
                   around: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """(P,) distance of each point (P, 3) to the mesh (vertices (V, 3), faces (T, 3)) [m].

    The faces around the `candidates` nearest vertices are searched (`around`: `vertex_faces` of
    the mesh, built here when not given): exact for points a few cm from a closed skin (what
    markers are), not for points far from any vertex.
    """
    from scipy.spatial import cKDTree

    from .attachments import _closest_on_triangles

    if points.shape[0] == 0:
        return np.zeros(0)
    around = vertex_faces(faces, vertices.shape[0]) if around is None else around
    _, near = cKDTree(vertices).query(points, k=candidates)
    cand = around[near].reshape(points.shape[0], -1)  # (P, candidates * K)
    ok = cand >= 0
    tri = faces[np.where(ok, cand, 0)]
    _, d2 = _closest_on_triangles(points[:, None], vertices[tri[..., 0]], vertices[tri[..., 1]], vertices[tri[..., 2]])
    return np.where(ok, np.sqrt(d2), np.inf).min(1)


def body_quality(
    model,
    betas: np.ndarray,
    rotmats: np.ndarray,
    translation: np.ndarray,
    observed: np.ndarray,
    valid: np.ndarray,
    fitted: np.ndarray,
    spot_vertices: np.ndarray,
    standoff: np.ndarray,
    *,
    sample_frames: int = 120,
    floor: float = 0.0,
) -> dict:
    """The body checks of a solved take (see the module docstring), a JSON-ready dict (mm, ratios).

    Args:
        model: the BodyModel; betas (B,); rotmats (F, J, 3, 3); translation (F, 3) SMPL trans [m].
        observed, valid, fitted: (F, M, 3) observed markers, (F, M) bool, (F, M, 3) fitted [m].
        spot_vertices: (M,) the layout spot of each marker (a vertex id).
        standoff: (M,) each marker's layout distance from the skin [m].
        sample_frames: frames posed for the skin, floor and spot measures (evenly spread).
        floor: the floor's height [m] that `floor_p05_mm` is measured from.
    """
    from pipeline.core.body.forward import pose_body
    from pipeline.core.normals import vertex_normals

    F = rotmats.shape[0]
    picks = np.unique(np.linspace(0, F - 1, min(F, sample_frames)).round().astype(int))
    standoff = np.asarray(standoff, np.float64)
    extra = np.maximum(standoff - BASE_STANDOFF, 0.0)
    around = vertex_faces(model.faces, model.vertex_count)
    skin, lowest, spot = [], [], []
    for f in picks:
        verts, _ = pose_body(model, betas, rotmats[f : f + 1], translation[f : f + 1])
        verts = verts[0]
        lowest.append(verts[:, 1].min())
        seen = np.flatnonzero(valid[f])
        if seen.size:
            skin.append(skin_distances(verts, model.faces, observed[f, seen].astype(np.float64), around=around) - extra[seen])
        normals = vertex_normals(verts, model.faces)[spot_vertices]
        spot.append(np.linalg.norm(fitted[f] - verts[spot_vertices] - standoff[:, None] * normals, axis=1))
    skin = np.concatenate(skin) if skin else np.zeros(0)
    spot_med = np.median(np.stack(spot), axis=0)
    out = dict(
        skin_median_mm=float(np.median(skin) * 1000) if skin.size else float("nan"),
        skin_p95_mm=float(np.percentile(skin, 95) * 1000) if skin.size else float("nan"),
        floor_p05_mm=float((np.percentile(lowest, 5) - floor) * 1000),
        spot_max_mm=float(spot_med.max() * 1000),
        spot_mm=[round(float(v) * 1000, 1) for v in spot_med],
        frames_checked=int(picks.size),
    )
    out.update(_shake(observed, valid, fitted))
    return out


def _shake(observed: np.ndarray, valid: np.ndarray, fitted: np.ndarray) -> dict[str, float]:
    """Second-difference magnitudes of fitted over observed markers where three frames are observed."""
    ok = valid[2:] & valid[1:-1] & valid[:-2]
    acc = lambda x: np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1)[ok]
    obs, fit = acc(observed.astype(np.float64)), acc(fitted.astype(np.float64))
    if obs.size == 0:
        return {"shake_median": float("nan"), "shake_p99": float("nan")}
    ratio = lambda q: float(np.percentile(fit, q) / max(np.percentile(obs, q), 1e-12))
    return {"shake_median": ratio(50), "shake_p99": ratio(99)}


def layer_quality(body_path, markers_path, *, sample_frames: int = 120) -> dict:
    """`body_quality` of a take from its body layer and markers layer (the composed result)."""
    import torch

    from usd_out.body import read_body_layer
    from usd_out.markers import read_markers_layer
    from warp_kernels.rotations import unitquat_to_rotmat

    body = read_body_layer(body_path)
    markers = read_markers_layer(markers_path)
    rotmats = unitquat_to_rotmat(torch.as_tensor(body.local_rotations)).numpy()
    return solved_quality(body.load_model(), markers, body.marker_labels, body.betas, rotmats, body.translation,
                          body.fitted_markers, sample_frames=sample_frames, excluded=body.excluded_markers)  # fmt: skip


def solved_quality(model, markers, labels: Sequence[str], betas, rotmats, translation, fitted, *, sample_frames: int = 120,
                   excluded: Collection[str] = ()) -> dict:  # fmt: skip
    """`body_quality` of a solve of `markers` (MarkerData) whose fitted markers (F, M, 3) carry `labels`,
    the floor the take's foot markers show (`floor.floor_height`; `floor_p05_mm` None where they
    do not stand on y = 0), without the markers the solve `excluded` (the take's labels)."""
    from pipeline.core.markers.layout import load_layout

    from .attachments import layout_spot
    from .floor import floor_height
    from .knee_centre import knee_centre_check, solved_knee_offsets

    layout = load_layout(markers.marker_set)
    take_col = {l: i for i, l in enumerate(markers.labels)}
    # the body's markers (a take's hand markers are checked by the hand solve, not against the body set)
    body = [k for k, l in enumerate(labels) if l in layout.labels and l not in excluded]
    labels, fitted = [labels[k] for k in body], np.asarray(fitted)[:, body]
    cols = [take_col[l] for l in labels]
    observed, valid = markers.positions[:, cols], markers.valid[:, cols]
    spot = np.array([layout_spot(model.v_template, layout.patches[layout.index(l)]) for l in labels])
    standoff = np.array([layout.distance_from_skin[layout.index(l)] for l in labels])
    floor = floor_height(markers.labels, markers.positions, markers.valid)
    out = body_quality(model, betas, rotmats, translation, observed, valid, fitted, spot, standoff, sample_frames=sample_frames,
                       floor=floor or 0.0)  # fmt: skip
    if floor is None:  # the take's feet do not stand on y = 0: the number would measure the lab, not the body
        out["floor_p05_mm"] = None
    out["spot_worst"] = labels[int(np.argmax(out["spot_mm"]))] if labels else None
    # every frame: the knee's turning circle needs the whole range of its bends
    out["knee_centre_mm"] = knee_centre_check(solved_knee_offsets(model, betas, rotmats, translation, markers.labels, markers.positions, markers.valid))
    return out


def body_checks(model, markers, result, *, sample_frames: int = 60) -> dict:
    """The body checks of one run for metrics.json and the report: `solved_quality` of a
    `SolvedTake` on the 24-joint `model` it was solved with (its excluded markers left out),
    rounded, without the per-marker list
    (`floor_p05_mm` relative to the take's floor, None where its feet do not stand on y = 0).
    """
    import torch

    from warp_kernels.rotations import unitquat_to_rotmat

    from pipeline.core.markers.layout import superset_to_set_labels

    rotmats = unitquat_to_rotmat(torch.as_tensor(result.local_rotations)).numpy()
    take_label = superset_to_set_labels(markers.marker_set)
    excluded = {take_label(e["label"]) for e in result.info.get("excluded_markers", [])}
    q = solved_quality(model, markers, result.marker_labels, result.betas, rotmats, result.translation, result.fitted_markers,
                       sample_frames=sample_frames, excluded=excluded)  # fmt: skip
    return {k: (round(v, 2) if isinstance(v, float) and np.isfinite(v) else v) for k, v in q.items() if k != "spot_mm"}


def body_check_phrases(checks: dict) -> list[str]:
    """`body_checks` in words, one phrase per check (the run summary and the report say them alike)."""
    floor = checks.get("floor_p05_mm")
    if floor is None:
        feet = "feet not checked (the take's floor is not at y = 0)"
    elif floor < 0:
        feet = f"lowest point {-floor:.0f} mm below the floor in 5 % of frames"
    else:
        feet = "lowest point on or above the floor in 95 % of frames"
    worst = f" (farthest: {checks['spot_worst']})" if checks.get("spot_worst") else ""
    knee = checks.get("knee_centre_mm")
    phrases = [] if knee is None else [f"knees turn {knee:.0f} mm from the solved knee joints (centre of the shank markers' circle)"]
    return [
        f"markers {checks['skin_median_mm']:.1f} mm from the skin, p95 {checks['skin_p95_mm']:.1f} mm (a marker on its base sits 9.5 mm)",
        feet,
        f"fitted markers within {checks['spot_max_mm']:.0f} mm of their layout spots{worst}",
        f"fit shakes {checks['shake_median']:.2f}x the markers (p99 {checks['shake_p99']:.2f}x)",
    ] + phrases
