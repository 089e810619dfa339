"""Keyframe message sizes (kbit) side by side: raw image, JPEG q90, CFAR cells as int32 pairs, the paper's
rectangles (int32 corners), and our lossless encoding; plus encode/decode time of our encoding. Then our
encoding against the rectangles' delta + Exp-Golomb code and zlib / lzma / bz2 (``tools.message_sizes``).

Run: python -m benchmarks.bench_message_size [--synthetic 20] [--seed 0] [--intensity-threshold T]
Other images (e.g. simulated missions): ``tools.message_sizes.size_rows(images, cfg)``, then
``markdown_table(rows)`` and ``comparison_table(rows)``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from benchmarks.sonar_images import ALONG_BEAMS, real_ping_image, synthetic_ping
from onboard_auv.cfar import cfar_detect, contacts
from onboard_auv.config import CfarConfig
from protocol.config import FrameConfig
from protocol.contacts import encode_contacts
from protocol.frames import fragment
from protocol.message import KeyframeMessage, SonarGeometry, encode_message
from tools.message_sizes import COMPRESSORS, size_rows

REAL_PING = Path(__file__).resolve().parents[1] / "tests" / "data" / "real" / "oculus_one_ping_8bit.raw"
COLUMNS = ("raw_image", "jpeg", "int32_pairs", "rectangles_int32", "encoded")


def keyframe_encode_ms(
    images: Iterable[NDArray], repeats: int = 3, cfg: CfarConfig | None = None, frame_cfg: FrameConfig | None = None
) -> tuple[list[float], list[float]]:
    """What the AUV does per keyframe after CFAR, timed ``repeats`` times per image: (ms of ``encode_contacts``,
    ms of that plus building the keyframe message, encoding it and cutting it into modem frames)."""
    cfg, frame_cfg = cfg or ALONG_BEAMS, frame_cfg or FrameConfig()
    encode_ms, total_ms = [], []
    for k, image in enumerate(images):
        cells = contacts(cfar_detect(image, cfg))
        encode_contacts(cells, image.shape)  # warm-up: the first call of a run pays for lazy imports and caches
        sonar = SonarGeometry(tuple(np.linspace(-1.13, 1.13, image.shape[1]).tolist()), 0.01, image.shape[0])
        for _ in range(repeats):
            t0 = time.perf_counter()
            blob = encode_contacts(cells, image.shape)
            t1 = time.perf_counter()
            msg = KeyframeMessage(
                1,
                k,
                1.7e9 + 5.5 * k,
                (1.0, 2.0, -5.0, 0.0, 0.0, 0.3),
                ((0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.01)),
                blob,
                sonar,
            )
            fragment(encode_message(msg), 1, k, frame_cfg)
            t2 = time.perf_counter()
            encode_ms.append((t1 - t0) * 1e3)
            total_ms.append((t2 - t0) * 1e3)
    return encode_ms, total_ms


def markdown_table(rows: list[dict[str, float | str]]) -> str:
    """Markdown table in kbit per keyframe, with mean and max rows over all images."""
    head = ["image", "contacts", "rects+singles"] + [f"{c} kbit" for c in COLUMNS] + ["bit/contact", "enc ms", "dec ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]

    def fmt(name: str, r: dict) -> str:
        vals = [name, f"{r['contacts']:.0f}", f"{r['rectangles']:.0f}+{r['single_cells']:.0f}"]
        vals += [f"{r[c] / 1000:.2f}" for c in COLUMNS]
        vals += [f"{r['bits_per_contact']:.2f}", f"{r['encode_ms']:.1f}", f"{r['decode_ms']:.1f}"]
        return "| " + " | ".join(vals) + " |"

    lines += [fmt(str(r["image"]), r) for r in rows]
    numeric = [k for k in rows[0] if k != "image"]
    for label, agg in (("**mean**", np.mean), ("**max**", np.max)):
        lines.append(fmt(label, {k: float(agg([r[k] for r in rows])) for k in numeric}))
    return "\n".join(lines)


RIVALS = ("rectangles_exp_golomb", *COMPRESSORS)


def comparison_table(rows: Sequence[dict[str, float | str]]) -> str:
    """Markdown table: waterline's encoding against the rectangles' delta + Exp-Golomb code and each
    general-purpose compressor (best of its inputs), in kbit and in % more than waterline's encoding
    (min / mean / max over the images at the end)."""
    head = ["image", "waterline kbit"] + [f"{r} kbit" for r in RIVALS] + [f"{r} % more" for r in RIVALS]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    more = {r: [100.0 * (float(row[r]) / float(row["encoded"]) - 1.0) for row in rows] for r in RIVALS}
    for i, row in enumerate(rows):
        best = {name: min((k for k in row if k.startswith(f"{name}_")), key=lambda k: float(row[k])) for name in COMPRESSORS}
        vals = [str(row["image"]), f"{float(row['encoded']) / 1000:.2f}", f"{float(row['rectangles_exp_golomb']) / 1000:.2f}"]
        vals += [f"{float(row[n]) / 1000:.2f} ({best[n].split('_', 1)[1]})" for n in COMPRESSORS]
        vals += [f"{more[r][i]:+.0f}" for r in RIVALS]
        lines.append("| " + " | ".join(vals) + " |")
    for label, agg in (("**min**", np.min), ("**mean**", np.mean), ("**max**", np.max)):
        lines.append("| " + " | ".join([label] + [""] * (1 + len(RIVALS)) + [f"{agg(more[r]):+.0f}" for r in RIVALS]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", type=int, default=20, help="number of synthetic 1000 x 512 pings")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--intensity-threshold", type=float, default=None, help="override the CFAR default")
    args = parser.parse_args()
    cfg = (
        ALONG_BEAMS
        if args.intensity_threshold is None
        else ALONG_BEAMS.model_copy(update={"intensity_threshold": args.intensity_threshold})
    )
    print(
        f"CFAR along each beam: {cfg.method}, train {cfg.train_cells}, guard {cfg.guard_cells}, Pfa {cfg.pfa}, "
        f"intensity >= {cfg.intensity_threshold:g} (the background rule off)\n"
    )
    print("Real Oculus ping (tests/data/real/oculus_one_ping_8bit.raw, 703 x 256, 8-bit):\n")
    real = size_rows([("real ping", real_ping_image(REAL_PING))], cfg)
    print(markdown_table(real) + "\n\n" + comparison_table(real))
    rng = np.random.default_rng(args.seed)
    synthetic = size_rows([(f"synthetic {i}", synthetic_ping(rng)) for i in range(args.synthetic)], cfg)
    print(f"\nSynthetic sonar-like pings (1000 ranges x 512 beams, seed {args.seed}):\n")
    print(markdown_table(synthetic) + "\n\n" + comparison_table(synthetic))


if __name__ == "__main__":
    main()
