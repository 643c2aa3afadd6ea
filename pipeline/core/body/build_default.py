"""Build the shipped default body model from the `anny` package (Apache-2.0).

    python -m pipeline.core.body.build_default [--samples 1500] [--out pipeline/assets/body_default.npz]
    python -m pipeline.core.body.build_default --hands   # the 52-joint SMPL-H-layout body, see build_default_hands

Steps (each checked by the report printed at the end):
1. Anny's 104-bone rig is reduced to SMPL's 24 joints: every SMPL joint takes one Anny bone
   (joint = that bone's head); dropped bones merge their skin weights into the nearest kept
   ancestor, except fingers and toes, which go to SMPL's hand and foot joints.
2. Anny's phenotype space (gender, age, muscle, weight, height, proportions) is sampled over adults
   (morphological age 18-70 years, Anny's WHO-calibrated distribution otherwise) and linearised
   by PCA into 10 shape components around the body of the mean phenotype, scaled so that the
   coefficients have unit variance over the sampled population (as SMPL's betas).
3. A sparse joint regressor (rows summing to 1) is fitted so that regressed joints follow Anny's
   bone heads over the sampled shapes, but for the knees (`knee_axis_fraction`): Anny's knee
   bone head sits at the top of its knee, 36 mm above the middle of the knee's own skin-weight
   blend on the mean body (0.301 of the stature, where the anthropometric knee axis is at
   ~0.285); each knee joint is moved down its shank to where its skin weights cross one half.
Needs `pip install anny` (the `build` extra); the first Anny build takes minutes and caches
~800 MB in ~/.cache/anny. Only the small .npz result is shipped.
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
import time
from pathlib import Path

import numpy as np

from .forward import pose_body, rotvec_to_rotmat
from .loaders import DEFAULT_MODEL_PATH, body_model_from_arrays, load_body_model, save_body_model
from .model import SMPL_JOINT_NAMES, SMPL_PARENTS, BodyModel

# SMPL joint -> the Anny bone whose head is the joint.
SMPL_TO_ANNY_BONE: dict[str, str] = {
    "pelvis": "root",
    "left_hip": "upperleg01.L", "right_hip": "upperleg01.R",
    "spine1": "spine03",
    "left_knee": "lowerleg01.L", "right_knee": "lowerleg01.R",
    "spine2": "spine02",
    "left_ankle": "foot.L", "right_ankle": "foot.R",
    "spine3": "spine01",
    "left_foot": "toe3-1.L", "right_foot": "toe3-1.R",
    "neck": "neck01",
    "left_collar": "clavicle.L", "right_collar": "clavicle.R",
    "head": "head",
    "left_shoulder": "upperarm01.L", "right_shoulder": "upperarm01.R",
    "left_elbow": "lowerarm01.L", "right_elbow": "lowerarm01.R",
    "left_wrist": "wrist.L", "right_wrist": "wrist.R",
    "left_hand": "finger3-1.L", "right_hand": "finger3-1.R",
}

# Groups that do not follow the nearest-kept-ancestor rule: SMPL has one joint for all fingers and
# one for all toes of a side (the palm's metacarpals stay with the wrist).
GROUP_RULES: tuple[tuple[str, str], ...] = (
    ("finger*.L", "left_hand"), ("finger*.R", "right_hand"),
    ("toe*.L", "left_foot"), ("toe*.R", "right_foot"),
)

# Anny is Z-up with -Y forward; ours is Y-up with +Z forward: p_ours = ANNY_TO_OURS @ p_anny.
ANNY_TO_OURS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

SHAPE_COUNT = 10
ADULT_AGE_YEARS = (18.0, 70.0)
REGRESSOR_CANDIDATES = 200
REGRESSOR_RIDGE = 1e-7
KNEE_JOINTS = (("left_knee", "left_ankle"), ("right_knee", "right_ankle"))
"""(knee, ankle) joint pairs whose knee joint `knee_axis_fraction` moves down the shank."""


def bone_groups(
    bone_labels: list[str],
    bone_parents: list[int],
    joint_bones: dict[str, str] = SMPL_TO_ANNY_BONE,
    joint_names: tuple[str, ...] = SMPL_JOINT_NAMES,
    group_rules: tuple[tuple[str, str], ...] = GROUP_RULES,
) -> np.ndarray:
    """Joint id (in `joint_names`, SMPL's by default) of every Anny bone, shape (104,).

    A bone named in `joint_bones` (joint -> bone) is its joint; else the first matching pattern of
    `group_rules` names its joint; else it goes to its nearest kept ancestor.
    """
    kept = {bone: joint_names.index(joint) for joint, bone in joint_bones.items()}
    groups = np.full(len(bone_labels), -1, dtype=np.int64)
    for b, label in enumerate(bone_labels):
        if label in kept:
            groups[b] = kept[label]
            continue
        rule = next((joint_names.index(j) for pattern, j in group_rules if fnmatch.fnmatch(label, pattern)), None)
        if rule is not None:
            groups[b] = rule
            continue
        ancestor = bone_parents[b]
        while bone_labels[ancestor] not in kept:
            ancestor = bone_parents[ancestor]
        groups[b] = kept[bone_labels[ancestor]]
    return groups


class AnnySource:
    """The Anny model in float64 with helpers returning arrays in our frame."""

    def __init__(self):
        import anny
        import torch

        self.torch = torch
        self.model = anny.Anny().to(dtype=torch.float64)
        self.labels = list(self.model.bone_labels)
        self.parents = [int(p) for p in self.model.bone_parents]
        self.faces = self.model.faces.cpu().numpy().astype(np.int64)
        self.distribution = anny.shape_distribution.SimpleShapeDistribution(
            self.model,
            morphological_age_distribution=torch.distributions.Uniform(
                torch.tensor(ADULT_AGE_YEARS[0], dtype=torch.float64),
                torch.tensor(ADULT_AGE_YEARS[1], dtype=torch.float64),
            ),
        )

    def sample_phenotypes(self, count: int, seed: int) -> dict[str, np.ndarray]:
        self.torch.manual_seed(seed)
        _, phenotypes = self.distribution.sample(count)
        return {k: v.cpu().numpy() for k, v in phenotypes.items()}

    def rest(self, phenotypes: dict[str, np.ndarray], chunk: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """Rest vertices (N, V, 3) and bone heads (N, 104, 3) in our frame."""
        count = len(next(iter(phenotypes.values())))
        vertices, heads = [], []
        with self.torch.no_grad():
            for start in range(0, count, chunk):
                kwargs = {k: self.torch.as_tensor(v[start:start + chunk]) for k, v in phenotypes.items()}
                out = self.model(phenotype_kwargs=kwargs)
                vertices.append(out["rest_vertices"].cpu().numpy())
                heads.append(out["rest_bone_heads"].cpu().numpy())
        return np.concatenate(vertices) @ ANNY_TO_OURS.T, np.concatenate(heads) @ ANNY_TO_OURS.T

    def dense_weights(self) -> np.ndarray:
        """(V, 104) skin weights."""
        weights = self.model.vertex_bone_weights.cpu().numpy()
        indices = self.model.vertex_bone_indices.cpu().numpy()
        dense = np.zeros((weights.shape[0], len(self.labels)))
        np.add.at(dense, (np.arange(weights.shape[0])[:, None], indices), weights)
        return dense

    def posed(self, phenotypes: dict[str, np.ndarray], world_rotations: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """Anny's own skinning with each bone taking the world rotation of its SMPL joint.

        Args:
            world_rotations: (N, J, 3, 3) world rotations G_j of our joints (our frame); `groups`
                maps each Anny bone to one of these J joints.
        Returns:
            (N, V, 3) posed vertices in our frame.
        """
        torch = self.torch
        kwargs = {k: torch.as_tensor(v) for k, v in phenotypes.items()}
        with torch.no_grad():
            rest = self.model(phenotype_kwargs=kwargs)
            rest_poses = rest["rest_bone_poses"]  # (N, 104, 4, 4), Anny frame
            G_anny = ANNY_TO_OURS.T @ world_rotations @ ANNY_TO_OURS  # into Anny's frame
            G_bones = torch.as_tensor(G_anny[:, groups])  # (N, 104, 3, 3)
            # 'world-orient': D_c is the bone's world orientation = G_c R_c; heads follow parents.
            delta = torch.eye(4, dtype=torch.float64).repeat(*G_bones.shape[:2], 1, 1)
            delta[..., :3, :3] = G_bones @ rest_poses[..., :3, :3]
            delta[:, 0, :3, 3] = rest_poses[:, 0, :3, 3]
            out = self.model(pose_parameters=delta, phenotype_kwargs=kwargs, pose_parameterization="world-orient")
        return out["vertices"].cpu().numpy() @ ANNY_TO_OURS.T


def fit_joint_regressor(vertices: np.ndarray, joints: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Sparse J_regressor (J, V) with rows summing to 1.

    Each joint is regressed from its REGRESSOR_CANDIDATES nearest template vertices by ridge
    least squares under the sum-to-one constraint (so a rigid motion of the mesh moves the joints
    with it). Anny's bone heads are linear in its blend shapes, so this is exact up to the ridge;
    a non-negative (convex) fit would cost 4-6 mm because joints sit off the local hull.

    Args:
        vertices: (N, V, 3) rest meshes of sampled shapes; joints: (N, J, 3) their joints.
        template: (V, 3) mean-shape mesh, to choose candidate vertices near each joint.
    """
    J = joints.shape[1]
    regressor = np.zeros((J, vertices.shape[1]))
    template_joints = joints.mean(axis=0)
    for j in range(J):
        near = np.argsort(np.linalg.norm(template - template_joints[j], axis=1))[:REGRESSOR_CANDIDATES]
        A = vertices[:, near, :].transpose(0, 2, 1).reshape(-1, len(near))  # (N*3, K)
        b = joints[:, j, :].reshape(-1)
        gram = A.T @ A
        ridge = REGRESSOR_RIDGE * np.trace(gram) / len(near)
        # KKT system of min |A w - b|^2 + ridge |w|^2 subject to sum(w) = 1.
        kkt = np.zeros((len(near) + 1, len(near) + 1))
        kkt[:-1, :-1] = 2 * (gram + ridge * np.eye(len(near)))
        kkt[:-1, -1] = kkt[-1, :-1] = 1.0
        rhs = np.concatenate([2 * A.T @ b, [1.0]])
        regressor[j, near] = np.linalg.solve(kkt, rhs)[:-1]
    return regressor


def fit_nonnegative_regressor(vertices: np.ndarray, joints: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Sparse non-negative J_regressor (J, V) with rows summing to 1 (each joint a convex
    combination of vertices), fitted like `fit_joint_regressor` over REGRESSOR_CANDIDATES nearest
    template vertices: non-negative least squares with the same relative ridge and the sum-to-one
    condition as a heavily weighted extra row, then renormalised. Suits joints inside a thin limb
    (fingers: 0.27 mm mean / 2.1 mm max on held-out Anny bodies against 0.16 / 1.1 mm for the
    signed fit, with ~22 vertices a joint instead of 200).
    """
    from scipy.optimize import nnls

    J, K = joints.shape[1], REGRESSOR_CANDIDATES
    regressor = np.zeros((J, vertices.shape[1]))
    template_joints = joints.mean(axis=0)
    for j in range(J):
        near = np.argsort(np.linalg.norm(template - template_joints[j], axis=1))[:K]
        A = vertices[:, near, :].transpose(0, 2, 1).reshape(-1, K)  # (N*3, K)
        b = joints[:, j, :].reshape(-1)
        scale = np.sqrt(np.trace(A.T @ A) / K)
        A_aug = np.vstack([A, 100.0 * scale * np.ones((1, K)), np.sqrt(REGRESSOR_RIDGE) * scale * np.eye(K)])
        b_aug = np.concatenate([b, [100.0 * scale], np.zeros(K)])
        w, _ = nnls(A_aug, b_aug, maxiter=50 * K)
        regressor[j, near] = w / w.sum()
    return regressor


def knee_axis_fraction(template: np.ndarray, weights: np.ndarray, joints: np.ndarray, knee: int, ankle: int, *, bins: int = 60) -> float:
    """Where along the shank (fraction of knee -> ankle, from the knee) the knee's skin weight
    crosses one half on the body `template` (V, 3) with skin `weights` (V, J) and joints (J, 3).

    Why: a skinned joint bends the mesh about itself, and a skin-weight blend is painted around
    the knee the artist saw; Anny's knee bone head sits at the top of it. The real takes agree:
    their knee markers (on the femoral epicondyles, the knee's axis) sit 15-36 mm below the head
    (9 takes, 3 layouts), and the subject's knee turns 27-37 mm below it (`knee_centre`).
    The vertices are those with some knee weight (> 0.01) within half a shank of the knee; each
    bin of the shank axis averages their knee weight, the crossing is interpolated between bins.
    """
    axis = joints[ankle] - joints[knee]
    length = float(np.linalg.norm(axis))
    t = (template - joints[knee]) @ axis / length**2  # (V,) 0 at the knee, 1 at the ankle
    radial = np.linalg.norm(template - joints[knee] - t[:, None] * axis, axis=1)
    limb = (weights[:, knee] > 0.01) & (radial < 0.5 * length) & (t > -0.5) & (t < 0.5)
    edges = np.linspace(-0.5, 0.5, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    index = np.digitize(t[limb], edges) - 1
    counts = np.bincount(index, minlength=bins)
    ok = counts > 0
    centres, mean = centres[ok], np.bincount(index, weights=weights[limb, knee], minlength=bins)[ok] / counts[ok]
    above = np.flatnonzero((mean[:-1] < 0.5) & (mean[1:] >= 0.5))  # the weight rises down the shank
    if above.size == 0:
        return 0.0
    b = above[0]
    return float(centres[b] + (0.5 - mean[b]) / (mean[b + 1] - mean[b]) * (centres[b + 1] - centres[b]))


def skeleton_joints(heads: np.ndarray, knee_fractions: dict[int, float], ankles: dict[int, int]) -> np.ndarray:
    """The body's joints (N, J, 3) from Anny's bone heads of its joints (N, J, 3): each knee
    `knee` moved `knee_fractions[knee]` of the way to its ankle `ankles[knee]`."""
    out = heads.copy()
    for knee, fraction in knee_fractions.items():
        out[:, knee] = heads[:, knee] + fraction * (heads[:, ankles[knee]] - heads[:, knee])
    return out


def site_joints(rest_joints: np.ndarray, heads: np.ndarray, ankles: dict[int, int]) -> np.ndarray:
    """The joints (J, 3) the marker sites (`markers.anatomy.SITES`) are placed from: the body's
    rest joints (J, 3), the knees at Anny's knee bone heads (J, 3) instead.

    Why: the leg sites were authored, and checked against the shared takes, around Anny's bone
    heads; moving the knee joint to its skin-weight axis improves how the leg bends, while moving
    the thigh, knee and shank patches with it made feed-forward p95 worse on 5 of 9 takes.
    """
    out = rest_joints.copy()
    for knee in ankles:
        out[knee] = heads[knee]
    return out


def grouped_weights(dense: np.ndarray, groups: np.ndarray, joint_count: int) -> np.ndarray:
    """(V, J) skin weights: each Anny bone's weights (dense (V, 104)) summed into its joint."""
    weights = np.zeros((dense.shape[0], joint_count))
    np.add.at(weights.T, groups, dense.T)
    return weights / weights.sum(axis=1, keepdims=True)


def sample_bodies(source: AnnySource, samples: int, seed: int, rest_count: int | None = None) -> dict:
    """The sampled adult bodies of the build, in our frame.

    `samples` training phenotypes (seed `seed`; their mean is the template's phenotype), of which
    the first `rest_count` (all if None) are built, and 200 held-out ones (seed `seed + 1`).
    """
    train = source.sample_phenotypes(samples, seed)
    held_out = source.sample_phenotypes(200, seed + 1)
    mean_phenotype = {k: v.mean(keepdims=True) for k, v in train.items()}
    count = samples if rest_count is None else min(rest_count, samples)
    train_vertices, train_heads = source.rest({k: v[:count] for k, v in train.items()})
    test_vertices, test_heads = source.rest(held_out)
    template_arr, template_heads = source.rest(mean_phenotype)
    return dict(
        train=train, held_out=held_out, mean_phenotype=mean_phenotype, train_vertices=train_vertices,
        train_heads=train_heads, test_vertices=test_vertices, test_heads=test_heads,
        template=template_arr[0], template_heads=template_heads,
    )


def build(samples: int, seed: int, log=print) -> tuple[BodyModel, dict]:
    t0 = time.perf_counter()
    source = AnnySource()
    log(f"anny model ready ({time.perf_counter() - t0:.0f} s)")
    groups = bone_groups(source.labels, source.parents)
    kept_bones = [source.labels.index(SMPL_TO_ANNY_BONE[name]) for name in SMPL_JOINT_NAMES]

    bodies = sample_bodies(source, samples, seed)
    train_vertices, train_heads, template = bodies["train_vertices"], bodies["train_heads"], bodies["template"]
    log(f"sampled {samples} + 200 adult bodies ({time.perf_counter() - t0:.0f} s)")

    # PCA around the mean-phenotype body: betas = 0 is exactly Anny's mean body.
    offsets = (train_vertices - template).reshape(samples, -1)
    _, singular, components = np.linalg.svd(offsets, full_matrices=False)
    scale = singular[:SHAPE_COUNT] / np.sqrt(samples)  # std of each coefficient
    # SVD signs are arbitrary: fix them so a positive coefficient raises the top of the head
    # (taller for the first component), else makes the largest entry positive.
    top = 3 * int(np.argmax(template[:, 1])) + 1
    for k in range(SHAPE_COUNT):
        pivot = components[k, top] if abs(components[k, top]) > 1e-4 else components[k, np.argmax(np.abs(components[k]))]
        components[k] *= np.sign(pivot)
    shapedirs = (components[:SHAPE_COUNT] * scale[:, None]).reshape(SHAPE_COUNT, -1, 3).transpose(1, 2, 0)
    explained = float((singular[:SHAPE_COUNT] ** 2).sum() / (singular**2).sum())

    weights = grouped_weights(source.dense_weights(), groups, 24)

    names = list(SMPL_JOINT_NAMES)
    ankles = {names.index(k): names.index(a) for k, a in KNEE_JOINTS}
    template_joints = bodies["template_heads"][0, kept_bones]
    knee_fractions = {k: knee_axis_fraction(template, weights, template_joints, k, a) for k, a in ankles.items()}
    all_vertices = np.concatenate([template[None], train_vertices[:400]])
    all_joints = skeleton_joints(np.concatenate([bodies["template_heads"][:, kept_bones], train_heads[:400, kept_bones]]), knee_fractions, ankles)
    J_regressor = fit_joint_regressor(all_vertices, all_joints, template)
    log("knee joints moved down the shank by " + ", ".join(
        f"{names[k]} {f:.3f} ({1e3 * f * np.linalg.norm(template_joints[a] - template_joints[k]):.0f} mm)" for (k, f), a in zip(knee_fractions.items(), ankles.values())))

    model = body_model_from_arrays(
        {
            "v_template": template,
            "shapedirs": shapedirs,
            "posedirs": np.zeros((template.shape[0], 3, 0)),
            "J_regressor": J_regressor,
            "weights": weights,
            "parents": np.asarray(SMPL_PARENTS),
            "faces": source.faces,
            "joint_names": np.array(SMPL_JOINT_NAMES),
            "source": "anny (Apache-2.0) reduced to SMPL layout by pipeline.core.body.build_default",
        },
        name="default",
        source="build",
    )
    context = dict(
        source=source, groups=groups, kept_bones=kept_bones, held_out=bodies["held_out"],
        test_vertices=bodies["test_vertices"], test_heads=bodies["test_heads"],
        mean_phenotype=bodies["mean_phenotype"], template=template, explained=explained, scale=scale,
        test_joints=skeleton_joints(bodies["test_heads"][:, kept_bones], knee_fractions, ankles), knee_fractions=knee_fractions,
        site_joints=site_joints(model.rest_joints(), template_joints, ankles),
    )
    return model, context


def verify(model: BodyModel, ctx: dict) -> dict[str, float]:
    """The numbers of the verification report (all in mm), for a model in SMPL's or SMPL-H's layout
    (`ctx["kept_bones"]`: the Anny bone of each of its joints, `ctx["groups"]`: the joint of each bone)."""
    report: dict[str, float] = {}
    report["rest_vs_anny_mean_max_mm"] = 1e3 * float(np.abs(model.v_template - ctx["template"]).max())

    # PCA: least-squares coefficients of each held-out body, then per-vertex error.
    basis = model.shapedirs.reshape(-1, model.shape_count)
    offsets = (ctx["test_vertices"] - model.v_template).reshape(len(ctx["test_vertices"]), -1)
    betas, *_ = np.linalg.lstsq(basis, offsets.T, rcond=None)
    recon = model.shaped_vertices(betas.T)
    err = np.linalg.norm(recon - ctx["test_vertices"], axis=-1)
    report["pca_heldout_mean_mm"] = 1e3 * float(err.mean())
    report["pca_heldout_max_mm"] = 1e3 * float(err.max())

    joints = model.rest_joints(betas.T)
    # against the skeleton it was fitted to (Anny's bone heads, the knees moved: `skeleton_joints`)
    targets = ctx["test_joints"] if "test_joints" in ctx else ctx["test_heads"][:, ctx["kept_bones"]]
    report["joint_regressor_heldout_mean_mm"] = 1e3 * float(np.linalg.norm(joints - targets, axis=-1).mean())
    rest = model.rest_joints()
    for k in ctx.get("knee_fractions", {}):  # the knee's site joint is Anny's knee bone head
        report[f"{model.joint_names[k]}_below_anny_head_mm"] = 1e3 * float(np.linalg.norm(rest[k] - ctx["site_joints"][k]))

    # Skinning: 45 degree rotations of single joints, ours vs Anny's own LBS, on the mean body.
    tests = {
        "hips": ("left_hip", "right_hip"), "knees": ("left_knee", "right_knee"),
        "spine": ("spine1", "spine2", "spine3"), "shoulders": ("left_shoulder", "right_shoulder"),
        "elbows": ("left_elbow", "right_elbow"), "neck": ("neck",),
    }
    source: AnnySource = ctx["source"]
    axes = np.eye(3)
    for group, names in tests.items():
        errors = []
        for name in names:
            for axis in axes:
                j = model.joint_names.index(name)
                rotmats = np.broadcast_to(np.eye(3), (1, model.joint_count, 3, 3)).copy()
                rotmats[0, j] = rotvec_to_rotmat(axis * np.pi / 4)
                ours, _ = pose_body(model, np.zeros((1, model.shape_count)), rotmats)
                world = _world_rotations(rotmats, model.parents)
                theirs = source.posed(ctx["mean_phenotype"], world, ctx["groups"])
                errors.append(np.linalg.norm(ours - theirs, axis=-1).mean())
        report[f"skinning_{group}_mean_mm"] = 1e3 * float(np.mean(errors))

    statures = [model.stature(b) for b in (-2 * np.eye(model.shape_count)[0], 2 * np.eye(model.shape_count)[0])]
    report["stature_mean_m"] = model.stature()
    report["stature_beta0_minus2_m"], report["stature_beta0_plus2_m"] = statures
    report["pca_explained_variance"] = ctx["explained"]
    return report


def _world_rotations(rotmats: np.ndarray, parents=SMPL_PARENTS) -> np.ndarray:
    world = np.zeros_like(rotmats)
    for j, p in enumerate(parents):
        world[:, j] = rotmats[:, j] if p < 0 else world[:, p] @ rotmats[:, j]
    return world


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline.core.body.build_default", description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=1500, help="adult bodies sampled for the PCA")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default: the shipped asset")
    parser.add_argument("--hands", action="store_true",
                        help="build the 52-joint SMPL-H-layout default with fingers (body_default_hands.npz) "
                             "from the shipped 24-joint one; see build_default_hands")
    args = parser.parse_args(argv)
    if args.hands:
        from .build_default_hands import run as run_hands

        return run_hands(args.samples, args.seed, args.out)
    args.out = DEFAULT_MODEL_PATH if args.out is None else args.out
    model, ctx = build(args.samples, args.seed)
    save_body_model(model, args.out, shape_std=ctx["scale"].astype(np.float32),
                    site_joints=ctx["site_joints"].astype(np.float32))
    shipped = load_body_model(args.out) if args.out != DEFAULT_MODEL_PATH else load_body_model("default")
    print_report(args.out, shipped, verify(shipped, ctx))
    return 0


def print_report(path: Path, model: BodyModel, report: dict[str, float]) -> None:
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): {model.vertex_count} vertices, "
          f"{model.joint_count} joints, {model.shape_count} shape components")
    print("verification report")
    for key, value in report.items():
        print(f"  {key:36s} {value:10.4f}")


if __name__ == "__main__":
    sys.exit(main())
