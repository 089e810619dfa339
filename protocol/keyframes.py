"""The keyframe rule shared by AUVs and the USV: moved >= Delta-T_min or turned >= Delta-R_min, at most one per interval."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from protocol.geometry import wrap_angle


class KeyframeConfig(BaseModel):
    """A new keyframe when the robot moved or turned enough since the last one, at most one per interval."""

    model_config = ConfigDict(extra="forbid")
    translation_m: float = Field(3.0, gt=0, description="Delta-T_min: distance moved since the last keyframe (lineage 3 m).")
    rotation_rad: float = Field(
        math.radians(30.0), gt=0, description="Delta-R_min: heading change since the last keyframe, rad (lineage 30 deg)."
    )
    min_interval_s: float = Field(1.0, ge=0, description="At most one keyframe per this many seconds (lineage 1 s).")


_SLACK_S = 1e-6


class KeyframeSelector:
    """Feed poses in time order; ``offer`` says whether this one is a keyframe (the first always is)."""

    def __init__(self, cfg: KeyframeConfig) -> None:
        self.cfg = cfg
        self.count = 0
        self.last: tuple[float, tuple[float, float, float]] | None = None  # (time, (x, y, theta)) of the last keyframe

    def offer(self, t: float, pose: tuple[float, float, float]) -> bool:
        """True (and remember it) if the pose at time t is a keyframe."""
        if self.last is not None:
            t0, (x0, y0, th0) = self.last
            # a microsecond of slack: stamps are absolute (~1.7e9 s), so an interval of exactly min_interval_s
            # (10 Hz revolutions) must not flip with the rounding of a clock offset
            if t - t0 < self.cfg.min_interval_s - _SLACK_S:
                return False
            moved = math.hypot(pose[0] - x0, pose[1] - y0) >= self.cfg.translation_m
            turned = abs(float(wrap_angle(pose[2] - th0))) >= self.cfg.rotation_rad
            if not (moved or turned):
                return False
        self.last = (float(t), (float(pose[0]), float(pose[1]), float(pose[2])))
        self.count += 1
        return True
