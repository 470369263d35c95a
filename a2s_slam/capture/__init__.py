"""Captures: the Frame model, the format adapters and the workspace they are ingested into."""

from a2s_slam.capture.formats import FORMATS, open_capture
from a2s_slam.capture.frame import CaptureSource, EncodedImage, Frame, FrameMeta

__all__ = ["FORMATS", "CaptureSource", "EncodedImage", "Frame", "FrameMeta", "open_capture"]
