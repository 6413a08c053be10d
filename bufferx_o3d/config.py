"""One pydantic config for the whole pipeline; defaults are the paper's Table A1 except where a field says why
(N_FPS; the local refinement, which the paper does not have). ``BufferXConfig.preset("paper")`` is Table A1.

Where the official code and the paper disagree, the choice is written next to the field.
Every module receives this object (or a sub-model of it); none reads globals or environment variables.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Iterable, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class BootstrappingConfig(_Section):
    """Sec. 4.1 geometric bootstrapping (Table A1, first block)."""

    voxel_rule: Literal["paper", "official"] = Field(
        "official",
        description=(
            "'paper': v = kappa * sqrt(s) with kappa 0.10 (spheric) / 0.15 (disc), Eq. 3. "
            "'official': v = alpha * sqrt(s) / 100 with alpha 1.5 (spheric) / 1.0 (disc), the public code's rule. "
            "The paper's kappa is ten times the code's and gives 0.24 m voxels on a 3DMatch fragment, where "
            "0.025 m is usual; the code's rule reproduces the usual voxel sizes, so it is the default."
        ),
    )
    kappa_spheric: float = Field(0.10, gt=0)
    kappa_disc: float = Field(0.15, gt=0)
    official_alpha_spheric: float = Field(1.5, gt=0)
    official_alpha_disc: float = Field(1.0, gt=0)
    tau_v: float = Field(0.05, gt=0, lt=1, description="sphericity threshold lambda3/lambda1")
    delta_v: float = Field(0.10, gt=0, le=1, description="share of points sampled for the PCA")
    min_voxel_size: float = Field(0.001, gt=0)
    # Density-aware radius (Eq. 5). Fractions, processed global scale first as in the official code.
    tau_radius: tuple[float, ...] = Field(
        (0.05, 0.02, 0.005), description="desired neighbour share per scale: global, middle, local"
    )
    num_radius_points: int = Field(2000, ge=10, description="N_r query points for the radius estimate")
    radius_fps_candidates: int = Field(
        8,
        ge=0,
        description="the N_r queries are farthest point samples of a random subset of at most "
        "radius_fps_candidates x N_r points (0: the whole cloud), as the keypoints are (see PatchConfig.fps_candidates)",
    )
    max_radius_support: int = Field(
        5_000,
        ge=100,
        description="at most this many cloud points (a random subset) are counted; the share "
        "stays unbiased, and N_r x support distances are ranked, so this bounds the estimate's cost",
    )
    r_max: float = Field(5.0, gt=0, description="radii are truncated at r_max (paper: min(r, r_max))")
    # Gravity alignment (official code, not in the paper): use global z as patch reference axis
    # when both clouds' smallest PCA axes point along z.
    gravity_alignment: bool = True
    gravity_axis_dot: float = Field(0.98, gt=0, le=1)
    gravity_agreement_dot: float = Field(0.96, gt=0, le=1)


class PatchConfig(_Section):
    """Sec. 4.2 multi-scale patch embedder (Table A1, second block)."""

    num_keypoints: int = Field(
        1250,
        ge=4,
        description="N_FPS keypoints per scale and cloud. The paper's Table A1 has 1500 (preset 'paper'); 1250 "
        "with 8 FPS candidates per keypoint took 0.81x the time at the same success on tuning seeds 5002-5003 "
        "(76 against 77 of 88 pairs; docs/results.md)",
    )
    fps_candidates: int = Field(
        8,
        ge=0,
        description="FPS runs on a random subset of at most fps_candidates x N_FPS points "
        "(0: the whole cloud); same coverage, FPS cost O(N N_FPS) bounded on dense clouds",
    )
    num_patch_points: int = Field(512, ge=16, description="N_patch points per patch")
    height: int = Field(7, ge=3, description="H: elevation bins of the cylindrical map")
    sectors: int = Field(20, ge=4, description="W: azimuth sectors of the cylindrical map")
    radial: int = Field(3, ge=1, description="radial shells of the spherical voxelization")
    descriptor_dim: int = Field(32, ge=4, description="D")
    network_width: int = Field(
        1,
        ge=1,
        le=8,
        description="width multiplier of the patch embedder's convolutions (1: 32-64-64-32 "
        "channels, about 0.1 M parameters; 3: about 0.8 M, toward the paper's network)",
    )
    chunk_size: int = Field(128, ge=1, description="patches per network forward (bounds memory)")


class KeypointBudgetConfig(_Section):
    """Coarse-to-fine keypoints inside a scale (:mod:`bufferx_o3d.keypoint_budget`): a scale starts with the first
    ``initial`` of its N_FPS keypoints (a prefix of the farthest point sample is one) and takes ``growth`` times as
    many while the cross-scale consensus is not decisive (fewer than ``decisive_inliers`` inliers, or a support
    margin over the best far hypothesis below ``decisive_margin``), up to all N_FPS."""

    initial: Optional[int] = Field(
        200,
        ge=4,
        description="keypoints per scale and cloud to start with; None: all N_FPS at once (the reference path, "
        "the pipeline before the budget; preset 'paper'). 200 with decisive_inliers 40 took 0.31-0.34x the time "
        "of the reference at the same success on tuning seeds 5002 and 5003 (41 of 44 pairs either way; "
        "docs/results/keypoint-budget.md)",
    )
    growth: float = Field(2.0, gt=1, description="each step multiplies the keypoints by this (the last takes all)")
    decisive_inliers: int = Field(
        40, ge=3, description="a scale takes no more keypoints once the consensus holds this many inliers ..."
    )
    decisive_margin: float = Field(
        1.66,
        ge=0,
        description="... and its winner leads the best far hypothesis by this support margin (the runner-up of "
        "bufferx_o3d.ambiguity on the consensus's Kabsch pose): by default ambiguity.min_margin's value, so that the "
        "budget stops early only on a consensus the success flag would accept; a number of its own, so that turning "
        "the flag's check off (min_margin 0) does not change the winner; 0: inliers alone (the rule before)",
    )


class MatchingConfig(_Section):
    """Sec. 4.3 hierarchical inlier search and the final solver."""

    mutual: bool = True
    inlier_factor: float = Field(
        1.0, gt=0, description="consensus threshold at the pivot = inlier_factor * the RANSAC distance"
    )
    range_factor: float = Field(
        0.5, ge=0, description="consensus threshold growth per metre from the pivot, in sectors (pi / W each)"
    )
    solver: Literal["ransac", "kiss_matcher", "consensus"] = "ransac"
    ransac_iterations: int = Field(50_000, ge=1)
    ransac_confidence: float = Field(0.999, gt=0, lt=1)
    ransac_distance_factor: float = Field(3.0, gt=0, description="RANSAC distance >= factor * voxel size")
    spacing_factor: float = Field(
        0.5,
        gt=0,
        description="RANSAC distance >= factor * keypoint spacing (FPS keypoints of two clouds are "
        "sampled independently, so true matches sit up to about half a spacing apart)",
    )
    min_inliers: int = Field(6, ge=3, description="fewer consensus inliers than this: no pose found")


class RefinementConfig(_Section):
    """Local refinement after the solver (:mod:`bufferx_o3d.refinement`); every distance is in bootstrapped voxels
    or derived from the solver's inlier distance, never in metres."""

    method: Literal["point_to_plane", "generalized_icp", "none"] = Field(
        "point_to_plane",
        description="Open3D ICP from the solver's pose: point-to-plane (target normals) or "
        "generalized ICP (both clouds' covariances); 'none' returns the solver's pose, as in the paper",
    )
    stages: int = Field(
        3,
        ge=1,
        description="ICP runs, the correspondence distance shrinking geometrically from "
        "the solver's inlier distance to fine_factor voxels",
    )
    max_iterations: int = Field(20, ge=1, description="ICP iterations per stage")
    fine_factor: float = Field(
        1.5,
        gt=0,
        description="last correspondence distance and the distance of the "
        "fitness / inlier RMSE, in voxels (Open3D's tutorial uses 1.5 voxels too)",
    )
    normal_neighbors: int = Field(20, ge=3, description="surface normals from this many nearest voxels")
    min_planarity: float = Field(
        0.1,
        ge=0,
        lt=1,
        description="points whose neighbourhood has a planarity "
        "(l2 - l3) / l1 below this (lines such as LiDAR rings, blobs) are not paired",
    )
    convergence: float = Field(
        0.05,
        gt=0,
        description="a stage ends when a step moves no point by more than this "
        "share of the stage's correspondence distance",
    )
    source_points: int = Field(
        1_500, ge=100, description="ICP moves a random subset of at most this many voxelized source points"
    )
    target_points: int = Field(
        20_000,
        ge=100,
        description="... onto a random subset of at most this many voxelized "
        "target points (the nearest-neighbour index and normals are built on it)",
    )
    max_motion_factor: float = Field(
        2.0,
        gt=0,
        description="the refined pose may move no consensus inlier by more "
        "than this x the solver's inlier distance, or it is rejected",
    )


class AmbiguityConfig(_Section):
    """Know the rival (:mod:`bufferx_o3d.ambiguity`): the best hypothesis far from the winner and the margin that
    ``success`` needs over it."""

    min_margin: float = Field(
        1.66,
        ge=0,
        description="success needs the winner's consensus inliers at least this many times the runner-up's "
        "(BufferXResult.margin); 0 turns the check off (the margin is still reported). Chosen on tuning seeds "
        "5007 and 6001 by benchmarks/calibration.py --choose (docs/success-flag.md)",
    )
    far_angle_deg: float = Field(
        10.0, gt=0, description="a hypothesis is far from the winner when it turns the source this much more"
    )
    far_distance_factor: float = Field(
        2.0,
        gt=0,
        description="... or moves the winner's consensus inliers by a median of more than this x the solver's "
        "inlier distance (the refinement's motion bound: closer poses are the same pose)",
    )
    fit_rivals: bool = Field(
        True,
        description="score the runner-up (refined like the winner) and the identity by their fit, for "
        "fitness_margin and the runner-up's fitness; success does not use them. False skips that work (the "
        "runner-up's pose is then its consensus pose, its fitness and fitness_margin NaN): for callers that judge "
        "the pose by other means (the pipelines' map fit, free space and consistency)",
    )
    min_repetition_margin: float = Field(
        1.6,
        ge=0,
        description="success needs the winner's structure fitness at least this many times that of its best far "
        "translation (ambiguity.translated_rivals: a corridor of identical doors, a street of identical buildings); "
        "0 turns the check off (and skips it). Chosen on tuning seeds 5007 and 6001 (docs/success-flag.md): the "
        "fooling corridor and street winners 1.37-1.58, right poses 1.62 and more",
    )
    repetition_voxel_factor: float = Field(
        0.25, gt=0, description="the repetition check's coarse voxel, in units of the smallest patch radius"
    )
    repetition_min_shift: float = Field(
        6.0, gt=0, description="the shortest translation it weighs, in units of the smallest patch radius"
    )
    repetition_max_planarity: float = Field(
        0.5, gt=0, le=1, description="structure points: planarity of their neighbourhood below this"
    )
    repetition_overlap_only: bool = Field(
        True, description="weigh only the source's structure points that the winner lays onto the target"
    )
    repetition_icp_steps: int = Field(
        5, ge=0, description="rigid ICP steps on the structure points for the winner and each shifted placement"
    )
    repetition_settle_factor: float = Field(
        2.0,
        ge=0,
        description="a far translation is settled by ICP and scored only when the share of its structure points "
        "within ICP's reach (a few hundred of them, before ICP) is at least the bar (the winner's structure fitness "
        "/ min_repetition_margin) / this factor; 0 settles every candidate. On 48 tuning registrations (seed 5002, "
        "fast and accurate) the candidates it skips scored at most 0.27 x the winner after ICP, the bar is 0.63 x",
    )
    repetition_turns: bool = Field(
        True,
        description="also weigh the winner turned by 90, 180 and 270 deg about the target's z axis (a LiDAR's "
        "vertical: a rectangular room, a square hall), each shifted to its best overlap, in the repetition check; "
        "a turned placement with less than 1/min_repetition_margin of the winner's fit within ICP's reach is not "
        "settled",
    )
    repetition_turn_axes: Literal["vertical", "principal"] = Field(
        "principal",
        description="the axes of those turns: 'vertical', the target's z axis only; 'principal', also a half turn "
        "about each principal axis of the structure the winner overlaps (an object seen from all sides, laid on its "
        "other side: a plank flipped about its normal)",
    )
    repetition_turn_points: int = Field(500, ge=10, description="structure points per cloud voting for a turn's shift")
    repetition_turn_candidates: int = Field(2, ge=1, description="histogram peaks refined and scored per turn")
    repetition_neighbors: int = Field(16, ge=4, description="neighbours of a point for its planarity")
    repetition_points: int = Field(
        1500, ge=10, description="structure points per cloud voting for the shifts (and moved by the ICP steps)"
    )
    repetition_candidates: int = Field(10, ge=1, description="histogram peaks refined and scored")


class BufferXConfig(_Section):
    """Everything BUFFER-X needs; `BufferXConfig()` is the zero-shot default (preset 'accurate'), and
    `BufferXConfig.preset("paper")` the paper's Table A1."""

    bootstrapping: BootstrappingConfig = Field(default_factory=BootstrappingConfig)
    patch: PatchConfig = Field(default_factory=PatchConfig)
    matching: MatchingConfig = Field(default_factory=MatchingConfig)
    refinement: RefinementConfig = Field(
        default_factory=RefinementConfig,
        description="local refinement after the solver; a bare method name is "
        "accepted too: BufferXConfig(refinement='none')",
    )
    ambiguity: AmbiguityConfig = Field(
        default_factory=AmbiguityConfig, description="the runner-up and the margin success needs over it"
    )
    keypoint_budget: KeypointBudgetConfig = Field(default_factory=KeypointBudgetConfig)
    scales: tuple[Literal["global", "middle", "local"], ...] = ("global", "middle", "local")
    early_exit_inliers: Optional[int] = Field(
        None, description="BUFFER-X++: stop after a scale once the consensus has this many inliers"
    )
    precision: Literal["auto", "bf16", "fp32"] = Field(
        "auto",
        description="the networks' precision. 'auto': bf16 autocast only where the hardware runs bf16 natively "
        "(x86 CPUs with AVX512-BF16 or AMX, CUDA devices with bf16), float32 everywhere else: AVX2-only CPUs "
        "emulate bf16 and ran 6-9x slower than float32 (bufferx_o3d.hardware.choose_precision)",
    )
    threads: int = Field(
        0,
        ge=0,
        description="torch and Open3D threads, set for the whole process when a BufferX is built (0: leave "
        "them, all cores by default). Give each of P parallel processes cores / P threads",
    )
    max_points: int = Field(2_000_000, ge=100, description="larger inputs are randomly subsampled first")
    seed: int = 0

    @model_validator(mode="before")
    @classmethod
    def _legacy_bf16(cls, data):
        """Configs written before ``precision`` had ``bf16: bool``, documented as "bf16 autocast on CPUs with
        AMX/AVX-512 bf16": True reads as 'auto', False as 'fp32'."""
        if isinstance(data, dict) and "bf16" in data:
            data = dict(data)
            bf16 = data.pop("bf16")
            if not isinstance(bf16, bool):
                raise ValueError(f"bf16 must be true or false, got {bf16!r} (use precision: auto, bf16 or fp32)")
            data.setdefault("precision", "auto" if bf16 else "fp32")
        return data

    @field_validator("refinement", mode="before")
    @classmethod
    def _refinement_by_name(cls, value):
        return {"method": value} if isinstance(value, str) else value

    @model_validator(mode="after")
    def _check(self) -> "BufferXConfig":
        if len(self.scales) == 0:
            raise ValueError("at least one scale is needed")
        if len(set(self.scales)) != len(self.scales):
            raise ValueError(f"scales repeat: {self.scales}")
        if len(self.bootstrapping.tau_radius) != 3:
            raise ValueError("tau_radius needs three values: global, middle, local")
        return self

    def with_overrides(self, overrides: Iterable[tuple[str, str, Any]]) -> "BufferXConfig":
        """A validated copy with ``(section, field, value)`` triples set, e.g. ``(("patch", "num_keypoints", 500),)``;
        section ``""`` names a top-level field (``("", "early_exit_inliers", 50)``)."""
        data = self.model_dump()
        for section, key, value in overrides:
            owner = data if section == "" else data.get(section)
            if not isinstance(owner, dict) or key not in owner or (section == "" and isinstance(owner[key], dict)):
                raise ValueError(f"unknown BUFFER-X setting {section + '.' if section else ''}{key}")
            owner[key] = value
        return type(self).model_validate(data)

    def network_signature(self) -> dict:
        """The settings a checkpoint depends on; stored with weights and checked at load."""
        p = self.patch
        return {
            "height": p.height,
            "sectors": p.sectors,
            "radial": p.radial,
            "descriptor_dim": p.descriptor_dim,
            # only when widened, so that checkpoints of the default width keep their hash
            **({"network_width": p.network_width} if p.network_width != 1 else {}),
        }

    def network_hash(self) -> str:
        blob = json.dumps(self.network_signature(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @classmethod
    def preset(cls, name: str) -> "BufferXConfig":
        """Named presets (README "Presets" has their measured success and time):

        - ``'accurate'``: the default, ``BufferXConfig()``: the paper's three scales with N_FPS 1250, the
          coarse-to-fine keypoint budget (:class:`KeypointBudgetConfig`) and the local refinement.
        - ``'paper'``: exactly the paper's Table A1 (N_FPS 1500, every keypoint at once) and its output, without the
          local refinement (FPS and the radius queries on 16 candidates per point, as this package did before; the
          paper samples the whole cloud).
        - ``'balanced'``: BUFFER-X++'s incremental scales with the middle one first (the strongest single scale
          in our benchmark runs and the paper's ablation), stopping once the consensus holds 50 inliers; hard
          pairs go on to the global and local scales.
        - ``'fast'``: the middle scale only, N_FPS 1000, its keypoint budget decisive at 30 consensus inliers (one
          scale's consensus): 0.64x / 0.71x the time of all 1,000 keypoints (0.88x / 0.82x at 40) at the same success on
          tuning seeds 5002 / 5003 (docs/results/keypoint-budget.md). It does not score the runner-up by its fit
          (``ambiguity.fit_rivals`` off: the runner-up's fitness and the fitness margin are NaN, success and every
          margin it uses are the same), which was a tenth to a fifth of its time.
        """
        if name == "accurate":
            return cls()
        if name == "paper":
            return cls(
                bootstrapping=BootstrappingConfig(radius_fps_candidates=16),
                patch=PatchConfig(num_keypoints=1500, fps_candidates=16),
                refinement=RefinementConfig(method="none"),
                keypoint_budget=KeypointBudgetConfig(initial=None),
            )
        if name == "balanced":
            return cls(scales=("middle", "global", "local"), early_exit_inliers=50)
        if name == "fast":
            return cls(
                scales=("middle",),
                patch=PatchConfig(num_keypoints=1000),
                keypoint_budget=KeypointBudgetConfig(decisive_inliers=30),
                ambiguity=AmbiguityConfig(fit_rivals=False),
            )
        raise ValueError(f"unknown preset {name!r}; choose accurate, paper, balanced or fast")
