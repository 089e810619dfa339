"""Cost of authenticated modem frames: tag bytes per frame, share of the payload, extra frames per keyframe
message, and HMAC time per frame, for 32/64/256-byte frames.

Run: python -m benchmarks.bench_auth_cost [--tag 4]
The messages are the example keyframe message and those of the real Oculus ping's CFAR contacts.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from protocol.config import FrameConfig
from protocol.frames import Reassembler, fragment
from protocol.message import encode_message, message_from_json

EXAMPLE = Path(__file__).resolve().parents[1] / "tools" / "examples" / "keyframe_message.json"
KEY = "benchmark-team-key"


def rows(tag: int, message: bytes) -> list[dict[str, float]]:
    out = []
    for size in (32, 64, 256):
        plain, keyed = FrameConfig(frame_size=size), FrameConfig(frame_size=size, key=KEY, tag_length=tag)
        fp, fk = fragment(message, 1, 1, plain), fragment(message, 1, 1, keyed)
        t0 = time.perf_counter()
        n = 2000
        for i in range(n):
            fragment(message, 1, i, keyed)
        t_frag = (time.perf_counter() - t0) / (n * len(fk)) * 1e6
        t0 = time.perf_counter()
        r = Reassembler(keyed)
        for i in range(n // len(fk) + 1):
            for f in fragment(message, 1, 10_000 + i, keyed):
                r.feed(f, 0.0)
        t_feed = (time.perf_counter() - t0) / ((n // len(fk) + 1) * len(fk)) * 1e6
        out.append(
            {
                "frame_B": size,
                "tag_B": keyed.tag_bytes,
                "payload_B_plain": plain.payload_capacity,
                "payload_B_keyed": keyed.payload_capacity,
                "tag_share_of_frame": keyed.tag_bytes / size,
                "payload_lost": 1 - keyed.payload_capacity / plain.payload_capacity,
                "message_B": len(message),
                "frames_plain": len(fp),
                "frames_keyed": len(fk),
                "wire_B_plain": len(fp) * size,
                "wire_B_keyed": len(fk) * size,
                "fragment_us_per_frame": t_frag,
                "verify_us_per_frame": t_feed,
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", type=int, default=4, help="tag length in bytes (4..15)")
    args = ap.parse_args()
    msg = encode_message(message_from_json(json.loads(EXAMPLE.read_text())))
    cols = (
        "frame_B",
        "tag_B",
        "payload_B_plain",
        "payload_B_keyed",
        "payload_lost",
        "message_B",
        "frames_plain",
        "frames_keyed",
        "wire_B_plain",
        "wire_B_keyed",
        "fragment_us_per_frame",
        "verify_us_per_frame",
    )
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows(args.tag, msg):
        print("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")


if __name__ == "__main__":
    main()
