"""Test helpers: a synthetic take folder (markers, body, garment layers + metrics) built with the real
writers, and headless Chromium.

The body walks forward on the default model with sinusoidal hips, knees, shoulders and elbows;
observed markers are the fitted ones plus noise, with gaps; the "garment" is the torso skin pushed
out 12 mm, sampled at 15 fps (half the take's 30 Hz) so the report must map times between them.
"""

from __future__ import annotations

import base64
import io
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.core.rig.quat import rotvec_to_unitquat

FPS = 30.0
FRAME_COUNT = 49  # odd: the 15 fps garment has a sample on the first and the last frame
FIRST_FRAME = 101
GARMENT_FPS = 15.0
GAPS = {"LFHD": (10, 21), "RKNE": (30, 49), "STRN": (0, 49)}  # label -> missing frames [start, end)


def synthetic_motion(joint_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation vectors (F, J, 3), translation (F, 3), frame numbers (F,) of a short walk."""
    t = np.arange(FRAME_COUNT) / FPS
    phase = 2 * np.pi * 1.1 * t
    j = {name: k for k, name in enumerate(joint_names)}
    rotvec = np.zeros((FRAME_COUNT, len(joint_names), 3))
    rotvec[:, j["pelvis"], 1] = 0.5 * t  # turns slowly
    rotvec[:, j["left_hip"], 0] = -0.45 * np.sin(phase)
    rotvec[:, j["right_hip"], 0] = 0.45 * np.sin(phase)
    rotvec[:, j["left_knee"], 0] = 0.35 * (1 - np.cos(phase))
    rotvec[:, j["right_knee"], 0] = 0.35 * (1 + np.cos(phase))
    rotvec[:, j["left_shoulder"], 0] = 0.4 * np.sin(phase)
    rotvec[:, j["right_shoulder"], 0] = -0.4 * np.sin(phase)
    rotvec[:, j["left_elbow"], 1] = -0.4 - 0.3 * np.sin(phase)  # flexion: -Y on the left, +Y on the right
    rotvec[:, j["right_elbow"], 1] = 0.4 - 0.3 * np.sin(phase)
    rotvec[:, j["spine2"], 1] = 0.12 * np.sin(phase)
    trans = np.stack([0.1 * np.sin(0.5 * t), 0.02 * np.abs(np.sin(phase)), 1.1 * t], axis=1)
    frames = FIRST_FRAME + np.arange(FRAME_COUNT)
    return rotvec, trans, frames


def _write_garment(path: Path, faces: np.ndarray, points: np.ndarray, frames: np.ndarray) -> None:
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(GARMENT_FPS)
    UsdGeom.Xform.Define(stage, "/Take")
    stage.SetDefaultPrim(stage.GetPrimAtPath("/Take"))
    mesh = UsdGeom.Mesh.Define(stage, "/Take/Garment")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32).reshape(-1)))
    attr = mesh.CreatePointsAttr()
    # Samples every other take frame: garment time code = seconds * GARMENT_FPS.
    for k in range(0, len(frames), 2):
        attr.Set(Vt.Vec3fArray.FromNumpy(points[k].astype(np.float32)), frames[k] / FPS * GARMENT_FPS)
    stage.SetStartTimeCode(frames[0] / FPS * GARMENT_FPS)
    stage.SetEndTimeCode(frames[-1] / FPS * GARMENT_FPS)
    stage.GetRootLayer().Save()


def make_take(directory: Path, *, garment: bool = True, metrics: bool = True) -> Path:
    """Write a synthetic take folder (markers.usdc, body.usdc, garment.usdc, metrics.json)."""
    from pipeline.core.body import load_body_model
    from pipeline.core.normals import vertex_normals
    from pipeline.core.body.forward import pose_body, rotvec_to_rotmat
    from pipeline.core.markers.data import MarkerData
    from pipeline.core.markers.layout import load_layout
    from pipeline.core.take import Take
    from usd_out.body import SolvedBody, write_body_layer
    from usd_out.markers import write_markers_layer
    from usd_out.stage import Provenance

    rng = np.random.default_rng(7)
    model = load_body_model("default")
    layout = load_layout("cmu41")
    rotvec, trans, frames = synthetic_motion(model.joint_names)
    betas = np.array([1.2, -0.6, 0.3, 2.4, 0.0, -0.2, 0.1, 0.5, -1.0, 0.2])
    vertices, _ = pose_body(model, betas, rotvec_to_rotmat(rotvec), trans)
    normals = vertex_normals(vertices, model.faces)
    fitted = np.stack([layout.marker_positions(v, n) for v, n in zip(vertices, normals)])
    observed = fitted + rng.normal(0.0, 0.006, fitted.shape)
    observed[:, 5] += 0.02  # one marker placed badly: a tall bar in the residual chart
    valid = np.ones(fitted.shape[:2], dtype=bool)
    for label, (a, b) in GAPS.items():
        valid[a:b, layout.index(label)] = False
    residuals = np.where(valid, np.linalg.norm(observed - fitted, axis=-1), np.nan)

    take = Take.from_directory(directory)
    directory.mkdir(parents=True, exist_ok=True)
    markers = MarkerData(
        labels=layout.labels,
        raw_labels=tuple(f"Synth:{s}" for s in layout.labels),
        positions=np.where(valid[..., None], observed, 0.0).astype(np.float32),
        valid=valid,
        frame_numbers=frames,
        fps=FPS,
        marker_set="cmu41",
        source=None,
        subject="Synth",
    )
    write_markers_layer(take.layer("markers"), markers, Provenance(stage="ingest"))
    result = SolvedBody(
        betas=betas,
        local_rotations=rotvec_to_unitquat(rotvec),
        translation=trans,
        fps=FPS,
        frame_numbers=frames,
        marker_labels=layout.labels,
        fitted_markers=fitted,
        residuals=residuals,
    )
    write_body_layer(take.layer("body"), result, Provenance(stage="solve"), model=model)

    sample_count = 0
    if garment:
        torso_joints = {model.joint_names.index(n) for n in ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar")}
        torso = np.isin(model.weights.argmax(axis=1), list(torso_joints))
        keep = torso[model.faces].all(axis=1)
        used = np.unique(model.faces[keep])
        remap = np.full(model.vertex_count, -1)
        remap[used] = np.arange(used.size)
        shirt = vertices[:, used] + 0.012 * normals[:, used]
        _write_garment(take.layer("garment"), remap[model.faces[keep]], shirt, frames)
        sample_count = len(range(0, FRAME_COUNT, 2))

    if metrics:
        take.write_metrics("ingest", {"source": "synthetic.c3d", "frame_count": FRAME_COUNT, "rate_hz": FPS,
                                      "missing_share": float(1 - valid.mean())})
        if garment:
            k = np.arange(sample_count)
            take.write_metrics("simulate", {
                "penetration_share": (0.002 + 0.002 * np.sin(k / 3.0) ** 2).tolist(),
                "penetration_max": (0.001 + 0.001 * np.cos(k / 4.0) ** 2).tolist(),
                "strain_max": (0.05 + 0.02 * np.sin(k / 2.0) ** 2).tolist(),
                "speed_max": (1.0 + 0.5 * np.sin(k / 5.0)).tolist(),
                "substeps": [4] * sample_count,
                "strain_mean": 0.012,
                "penetration_share_peak": 0.004,
            })
        take.write_metrics("run", {"status": "ok", "seconds": 9.5, "stages": {
            "ingest": {"status": "up to date", "seconds": 0.0, "layers": ["markers.usdc"]},
            "solve": {"status": "ran", "seconds": 4.25, "layers": ["body.usdc"]},
            "simulate": {"status": "ran", "seconds": 5.0, "layers": ["garment.usdc"]},
        }})
    return directory


def read_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


CHROMIUM_FLAGS = (
    # As the machine notes require: no sandbox as root, no GPU, and no background connections
    # (this machine's closed network refuses them, many at a time).
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--hide-scrollbars", "--enable-logging=stderr", "--v=0",
)


def install_chromium() -> str | None:
    """Install Debian's chromium when missing (as root with apt-get); its path or None."""
    import os
    import shutil
    import subprocess

    if shutil.which("chromium"):
        return shutil.which("chromium")
    if not shutil.which("apt-get") or os.geteuid() != 0:
        return None
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for command in (["apt-get", "install", "-y", "-q", "chromium"],
                    ["apt-get", "update", "-q"], ["apt-get", "install", "-y", "-q", "chromium"]):
        try:
            subprocess.run(command, env=env, capture_output=True, timeout=600, check=False)
        except (OSError, subprocess.TimeoutExpired):
            return None
        if shutil.which("chromium"):
            break
    return shutil.which("chromium")


def run_chromium(chromium: str, url: str, profile: Path, *extra: str, timeout: float = 90.0):
    """Run headless Chromium on `url` with a fresh profile; the CompletedProcess (text)."""
    import subprocess

    return subprocess.run(
        [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *extra, url],
        capture_output=True, text=True, timeout=timeout, check=False,
    )


def console_lines(stderr: str) -> list[str]:
    """The page's console messages (errors, uncaught exceptions, logs) in Chromium's stderr log."""
    return [line for line in stderr.splitlines() if ":CONSOLE" in line]


class _Page(HTMLParser):
    """Section ids, <img> sources and every src / href of a page."""

    def __init__(self):
        super().__init__()
        self.sections: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.tags: list[str] = []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append(tag)
        if tag == "section":
            self.sections.append(attrs.get("id", ""))
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        for key in ("src", "href"):
            if key in attrs:
                self.links.append(attrs[key])


def parse_page(path: Path) -> tuple[str, _Page]:
    html = Path(path).read_text()
    parser = _Page()
    parser.feed(html)
    return html, parser


def decode(uri: str) -> Image.Image:
    match = re.fullmatch(r"data:image/(png|gif);base64,([A-Za-z0-9+/=]+)", uri)
    assert match, f"not an inline PNG/GIF: {uri[:60]}"
    image = Image.open(io.BytesIO(base64.b64decode(match.group(2))))
    image.load()
    assert image.format.lower() == match.group(1)
    return image


def pixel_std(image: Image.Image) -> float:
    return float(np.asarray(image.convert("RGB"), dtype=np.float64).std())


def colour_share(rgb: np.ndarray, test) -> float:
    r, g, b = (rgb[..., k].astype(int) for k in range(3))
    return float(test(r, g, b).mean())
