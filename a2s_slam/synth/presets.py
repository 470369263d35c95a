"""Typed presets of the synthetic world: how many videos of what size, over how many days."""

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Preset(BaseModel):
    """One synthetic world to generate. ``videos`` agent videos (plus one walkthrough without the
    agent) spread over ``days`` days; each day may move furniture, each video has its own light."""
    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    videos: int = Field(ge=1, description="agent videos (the walkthrough comes on top)")
    frames: int = Field(ge=2, description="frames per agent video")
    walkthrough_frames: int = Field(ge=2, description="frames of the walkthrough (no agent)")
    days: int = Field(ge=1, description="days the agent videos are spread over; the walkthrough is day 0")
    width: int = Field(ge=8, description="RGB width (pixels)")
    height: int = Field(ge=8, description="RGB height (pixels)")
    depth_stride: int = Field(1, ge=1, description="depth at 1/N of the RGB resolution, spanning the same field "
                              "(rendered on its own grid, as a phone's depth map; 1: the same size)")
    agent: Literal["cat", "dog", "person"] = "cat"
    fps: float = Field(10.0, gt=0, description="frame rate of the videos")
    hfov_deg: float = Field(67.6, gt=10, lt=150, description="horizontal field of view (an iPhone's, landscape)")
    jpeg_quality: int = Field(92, ge=50, le=100)

    @model_validator(mode="after")
    def _depth_grid(self):
        if self.width % self.depth_stride or self.height % self.depth_stride:
            raise ValueError(f"width {self.width} and height {self.height} must be multiples of "
                             f"depth_stride {self.depth_stride}")
        return self

    @property
    def depth_size(self) -> tuple[int, int]:
        return self.width // self.depth_stride, self.height // self.depth_stride

    @property
    def total_frames(self) -> int:
        return self.videos * self.frames + self.walkthrough_frames


PRESETS = {
    "tiny": Preset(name="tiny", videos=3, frames=40, walkthrough_frames=40, days=2, width=96, height=72),
    "demo": Preset(name="demo", videos=6, frames=300, walkthrough_frames=300, days=3, width=192, height=144),
    "month": Preset(name="month", videos=26, frames=577, walkthrough_frames=600, days=9, width=192, height=144),
}


def get_preset(name: str, **overrides) -> Preset:
    """A named preset, with fields overridden (e.g. ``agent="person"`` for the biped)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    base = PRESETS[name].model_dump()
    base.update({k: v for k, v in overrides.items() if v is not None})
    return Preset(**base)
