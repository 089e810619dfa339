"""Parameters of the simulated AUV -> USV acoustic links (``tools.link``); the per-frame faults are off by default."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class LinkConfig(BaseModel):
    """Bandwidth, latency and fault probabilities of one simulated acoustic link."""

    model_config = ConfigDict(extra="forbid")
    bandwidth_bps: float = Field(
        5000.0, gt=0, description="Bit rate of the channel; frames are serialised one after another at this rate."
    )
    slot_s: float = Field(2.0, gt=0, le=600, description="Shared channel: length of each AUV's TDMA slot (the AUVs take turns).")
    guard_s: float = Field(
        0.5,
        ge=0,
        le=600,
        description="Shared channel: silent end of every slot, for the last frame to arrive before the next AUV's slot (0.5 s = 750 m).",
    )
    max_age_s: float = Field(
        60.0, gt=0, description="Shared channel: a queued frame that would wait longer than this for its slot is dropped."
    )
    loss_range_m: float = Field(
        5000.0,
        ge=0,
        description="Shared channel: range-dependent loss of a frame sent with a range: 1 - exp(-range / this) on top of `loss` (2 % at 100 m; 0 = none).",
    )
    latency_s: float = Field(0.5, ge=0, description="Propagation delay when no range is given (about 750 m at 1500 m/s).")
    sound_speed_mps: float = Field(1500.0, gt=0, description="Speed of sound, for the delay of a frame sent with a range.")
    loss: float = Field(0.0, ge=0, le=1, description="Probability that a frame is lost.")
    dup: float = Field(0.0, ge=0, le=1, description="Probability that a frame arrives twice.")
    dup_delay_s: float = Field(1.0, ge=0, description="A duplicate arrives up to this much after the original (uniform).")
    reorder: float = Field(0.0, ge=0, le=1, description="Probability that a frame is held back and may arrive after later ones.")
    reorder_delay_s: float = Field(3.0, ge=0, description="Extra delay of a held-back frame, uniform in [0, this].")
    bitflip: float = Field(0.0, ge=0, le=1, description="Probability that a delivered copy of a frame has bit errors.")
    bitflip_max_bits: int = Field(3, ge=1, description="A corrupted copy has 1 .. this many flipped bits (uniform).")
