"""Parameters of the modem frame layer (``protocol.frames``), and the base of config sections with renamed keys."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, SecretStr, model_validator

HEADER_BYTES = 10  # version|tag length, robot id, u32 sequence, fragment index, fragment count, u16 payload length
CRC_BYTES = 2  # CRC-16/CCITT-FALSE over everything before it
MIN_KEY_CHARS = 8


class RenamedKeys(BaseModel):
    """A config section whose keys were renamed (to carry their units): ``RENAMED`` maps each old key to its new
    one. Old keys are still read, with a ``DeprecationWarning``; giving both is an error."""

    RENAMED: ClassVar[dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _read_old_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not cls.RENAMED.keys() & data.keys():
            return data
        data = dict(data)
        for old, new in cls.RENAMED.items():
            if old in data:
                if new in data:
                    raise ValueError(f"both {old!r} and its new name {new!r} are given")
                warnings.warn(
                    f"config key {cls.__name__}.{old} is now {new!r}; the old name will go", DeprecationWarning, stacklevel=2
                )
                data[new] = data.pop(old)
        return data


class FrameConfig(BaseModel):
    """Fixed-size modem frames: size, authentication, replay window and reassembly bounds."""

    model_config = ConfigDict(extra="forbid")
    frame_size: int = Field(
        64,
        ge=24,
        le=4096,
        description="Bytes per frame. 64 fits one EvoLogics instant message (<= 64 B) and a WHOI Micromodem PSK "
        "frame (64 B; 4 per 256-B frame) at 25% overhead with a 4-byte tag; use 32 for Micromodem FH-FSK.",
    )
    parity: float = Field(
        1.0,
        ge=0.0,
        le=8.0,
        description="Erasure coding: a message of k fragments also gets ceil(parity * k) Reed-Solomon parity fragments, "
        "and any k of them rebuild it (0 = none). The AUV never hears back, so this is its defence against frame loss: "
        "1.0 doubles the frames and, with 37 % of frames lost, delivers ~88 % of 5-fragment messages.",
    )
    repeats: int = Field(
        1,
        ge=1,
        le=8,
        description="Send each message's frames this many times (the AUV never hears back, so repetition is its only "
        "defence against loss); the USV combines intact copies of the same fragment and counts the rest as duplicates.",
    )
    key: SecretStr | None = Field(None, description="Per-team key (UTF-8, >= 8 characters) for the HMAC-SHA256 frame tag.")
    authenticate: bool | None = Field(None, description="Tag and verify frames; None means: on exactly when a key is set.")
    tag_length: int = Field(4, ge=4, le=15, description="Bytes of the truncated HMAC-SHA256 tag (forgery odds 2^-8n per try).")
    replay_window: int = Field(
        64, ge=1, le=4096, description="Messages: with authentication, a sequence this far below the newest seen is a replay."
    )
    message_timeout_s: float = Field(120.0, gt=0, description="Drop a message still incomplete this long after its first frame.")
    max_pending_messages: int = Field(
        32, ge=1, le=4096, description="Incomplete messages held at once (all robots); the least recently fed is evicted."
    )

    @model_validator(mode="after")
    def _check(self) -> FrameConfig:
        if self.key is not None and len(self.key.get_secret_value()) < MIN_KEY_CHARS:
            raise ValueError(f"key must have at least {MIN_KEY_CHARS} characters")
        if self.authenticate and self.key is None:
            raise ValueError("authenticate is on but no key is set")
        if self.payload_capacity < 4:
            raise ValueError(f"frame_size {self.frame_size} leaves no room for a payload after header, tag and CRC")
        return self

    @property
    def authenticated(self) -> bool:
        return self.key is not None if self.authenticate is None else self.authenticate

    @property
    def tag_bytes(self) -> int:
        """Tag length on the wire: ``tag_length`` when authenticated, else 0."""
        return self.tag_length if self.authenticated else 0

    @property
    def payload_capacity(self) -> int:
        """Message bytes one frame carries."""
        return self.frame_size - HEADER_BYTES - self.tag_bytes - CRC_BYTES

    def key_bytes(self) -> bytes | None:
        return None if self.key is None or not self.authenticated else self.key.get_secret_value().encode("utf-8")
