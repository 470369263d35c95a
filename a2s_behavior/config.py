"""The behaviour config (configs/behavior.yaml; every key documented in docs/behavior.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from a2s_behavior.encode import WindowSpec
from a2s_slam.config import StrictModel


class DataConfig(StrictModel):
    dataset: Literal["synthetic", "eth-ucy", "dog", "motion"] = "synthetic"
    fps: float = Field(10.0, gt=0, description="the rate windows are cut at (motions must match it)")
    past: int = Field(8, ge=2, description="observed frames, the current one included (T' = 0.8 s at 10 fps)")
    future: int = Field(56, ge=2, description="predicted frames (T* = 5.6 s at 10 fps)")
    stride: int = Field(2, ge=1, description="frames between training windows")
    max_observers: int = Field(1, ge=1, description="observers encoded, nearest first")
    crop_cells: tuple[int, int, int] = (32, 32, 8)
    crop_voxel: float = Field(0.2, gt=0)
    root: str | None = Field(None, description="dataset folder (eth-ucy, dog; default shared/data/... beside the "
                             "repository) or, for synthetic, a world written by a2s-synth (default: simulated, "
                             "no rendering)")
    scene: Literal["eth", "hotel", "univ", "zara1", "zara2"] = Field("eth", description="eth-ucy: the left-out scene")
    history: bool = Field(False, description="eth-ucy: ω_h, a map of where the file's pedestrians have been "
                          "seen up to the current step (never later), all and by direction of motion, cropped "
                          "in the agent's ego frame (16 x 16 cells of 0.75 m; adapters.eth_ucy.history_maps); "
                          "motion: the files' 'context' maps")
    heading_steps: int = Field(1, ge=1, description="eth-ucy: a pedestrian faces the way it moved over its last "
                               "N steps (never a later one: the ego frame is the last observed step's pose)")
    videos: int = Field(200, ge=2, description="synthetic: simulated agent videos")
    frames: int = Field(600, ge=10, description="synthetic: frames per simulated video")
    days: int = Field(50, ge=1, description="synthetic: days (the furniture moves between days)")
    world_seed: int = Field(1, description="synthetic: the simulated world's seed")
    test_videos: int = Field(8, ge=1, description="synthetic: the last videos, held out for evaluation")
    test_fraction: float = Field(0.25, gt=0, lt=1, description="dog: the end of each clip held out")
    train_files: list[str] = Field(default_factory=list, description="motion: training .npz files")
    test_files: list[str] = Field(default_factory=list, description="motion: evaluation .npz files")

    def spec(self, ego: bool = True) -> WindowSpec:
        return WindowSpec(self.past, self.future, self.fps, self.stride, ego, tuple(self.crop_cells), self.crop_voxel)


class ModelConfig(StrictModel):
    method: Literal["hierarchical", "one_stage", "gaussian", "location_prior"] = "hierarchical"
    use_observer: bool = True  # ω_o
    use_scene: bool = True  # ω_s
    use_past: bool = True  # ω_p
    use_place: bool = Field(False, description="ω_w: the agent's pose in the world frame at the current time "
                            "(x, y and the heading's cos and sin, normalised), for data without a scene map "
                            "whose files share one place's frame (ETH/UCY: crowds_zara01-03, students001/003 and "
                            "uni_examples)")
    frame: Literal["ego", "world"] = "ego"
    code_dim: int = Field(64, ge=4)
    shared_codes: bool = Field(True, description="one set of ω encoders for every stage (False: each stage, "
                               "goal, path and body, has its own)")
    goal_hidden: int = Field(128, ge=16)
    goal_stage: Literal["diffusion", "hypotheses"] = Field(
        "diffusion", description="the hierarchical model's goal stage: a goal denoiser (the reference's), or "
        "a head that predicts goal_hypotheses goals at once, trained by a relaxed winner-takes-all loss (for "
        "best-of-K benchmarks: it optimises what they score); the baselines keep their own goal stage")
    goal_hypotheses: int = Field(20, ge=1, description="goal_stage hypotheses: goals per window (K ≤ this; a "
                                 "smaller K takes the k-means centres of them)")
    path_stage: Literal["diffusion", "hypotheses"] = Field(
        "diffusion", description="the hierarchical model's path stage: the path ControlUNet controlled by the goal "
        "(the reference's), or (with goal_stage hypotheses) the goal head predicting each hypothesis's whole path, "
        "its goal the path's end; the body stage is unchanged")
    path_final_weight: float = Field(1.0, ge=0, description="path_stage hypotheses: the weight of a hypothesis's "
                                     "final position error beside its mean one, in its cost (1: ADE + FDE)")
    path_best_of: Literal["joint", "separate"] = Field(
        "joint", description="path_stage hypotheses: one winner per window by ADE + w FDE (joint), or the ADE's "
        "and the FDE's winners apart, as best-of-K scores them (separate: min ADE + w min FDE)")
    unet_base: int = Field(32, ge=8)
    unet_levels: int = Field(2, ge=1, le=4)

    @model_validator(mode="after")
    def _path_head_needs_goal_head(self):
        if self.path_stage == "hypotheses" and self.goal_stage != "hypotheses":
            raise ValueError("model.path_stage hypotheses needs model.goal_stage hypotheses (one head predicts "
                             "the goals and their paths)")
        return self


class DiffusionConfig(StrictModel):
    steps: int = Field(50, ge=2)
    schedule: Literal["cosine", "linear"] = "cosine"
    cond_drop: float = Field(0.1, ge=0, lt=1, description="condition dropout for classifier-free guidance")
    guidance: float = Field(1.0, ge=0, description="classifier-free guidance scale (1: conditional, 0: unconditional)")
    sampler: Literal["ddpm", "ddim"] = Field("ddpm", description="sampler of the path and body stages (and the "
                                             "1-stage model); eval.sampler overrides it for the evaluation")
    goal_sampler: Literal["ddpm", "ddim"] = Field("ddpm", description="sampler of the goal stage (an MLP: all "
                                                  "50 steps cost a few ms)")
    ddim_steps: int = Field(10, ge=1)
    goal_pool: int = Field(0, ge=0, description="a goal denoiser (hierarchical, not a hypotheses head), Gaussian "
                           "and location prior: sample this many goals per window and keep the centres of K "
                           "k-means clusters of them as the K goals (Y-Net's test-time sampling trick; 0 or at "
                           "most K: the K goals as sampled)")
    clip_x0: float | None = Field(5.0, gt=0, description="bound of the predicted x0 while sampling, in standard "
                                  "deviations of the training data (null: unbounded)")


class TrainConfig(StrictModel):
    steps: int = Field(4000, ge=1)
    batch: int = Field(64, ge=1)
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(1e-4, ge=0, description="AdamW's decoupled weight decay")
    seed: int = 0
    checkpoint_every: int = Field(500, ge=1)
    # Augmentation of the windows of a batch, in the ego frame; only for data without a scene or a
    # body (a crop and a skeleton have a handedness and a size that these would have to follow).
    mirror: bool = Field(False, description="flip each window left-right with probability 1/2 (y and the "
                         "heading's sine change sign)")
    speed_scale: float = Field(1.0, ge=1.0, description="scale each window's positions (past, future, "
                               "observers) by a log-uniform factor in [1/s, s]: the same path walked "
                               "faster or slower (1: off)")
    clutter: float = Field(0.0, ge=0, le=1, description="data.history: overlay each window's history map, "
                           "with this probability, with another training window's (their cellwise maximum), so "
                           "that the head learns that a map may hold more than bears on its path, as a crowd's "
                           "does (0: off)")

    @property
    def augments(self) -> bool:
        return self.mirror or self.speed_scale != 1.0


class EvalConfig(StrictModel):
    k: int = Field(16, ge=1, description="samples per window (minADE over K)")
    trials: int = Field(12, ge=1, description="repeats (mean ± std)")
    max_windows: int = Field(200, ge=1, description="test windows (evenly spaced) per trial")
    sampler: Literal["ddpm", "ddim"] = Field("ddim", description="the sampler evaluated (ddim: diffusion.ddim_steps "
                                             "deterministic steps; ddpm: all diffusion.steps)")
    # eth-ucy: "every" 8 + 12 window of a test pedestrian (Trajectron++, MID and AgentFormer, which LED builds
    # on; eth 364 windows), or only spans where at least two pedestrians are complete ("social-gan", its
    # loader's rule; eth 181). Published figures mix the two (BENCHMARKS.md)
    test_windows: Literal["every", "social-gan"] = "every"


class BehaviorConfig(StrictModel):
    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    diffusion: DiffusionConfig = DiffusionConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()

    def spec(self) -> WindowSpec:
        """The windows this config's model reads: the data's, in the model's frame (ego or world)."""
        return self.data.spec(ego=self.model.frame == "ego")


# The methods of the evaluation table: ours, the baselines and the ablations, as config overrides.
VARIANTS: dict[str, dict] = {
    "ours": {},
    "location_prior": {"model.method": "location_prior"},
    "gaussian": {"model.method": "gaussian"},
    "one_stage": {"model.method": "one_stage"},
    "no_observer": {"model.use_observer": False},
    "no_scene": {"model.use_scene": False},
    "world_frame": {"model.frame": "world"},
}


def variant(cfg: BehaviorConfig, name: str) -> BehaviorConfig:
    """``cfg`` with the overrides of the table row ``name`` (see ``VARIANTS``)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown method {name!r}; choose from {', '.join(VARIANTS)}")
    out = cfg.model_copy(deep=True)
    for key, value in VARIANTS[name].items():
        section, field = key.split(".")
        setattr(getattr(out, section), field, value)
    return out
