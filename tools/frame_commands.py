"""``waterline frame encode|decode``: keyframe messages (JSON) to modem frames (binary) and back."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError

from protocol.config import FrameConfig
from protocol.errors import ConfigError, FrameError, WaterlineError
from protocol.frames import Reassembler, fragment, infer_frame_size, split_frames
from protocol.message import decode_message, encode_message, message_from_json, message_to_json

KEY_ENV = "WATERLINE_FRAME_KEY"


def _frame_config(frame_size: int, key: str | None, parity: float | None = None) -> FrameConfig:
    try:
        return FrameConfig(frame_size=frame_size, key=key, **({} if parity is None else {"parity": parity}))
    except ValidationError as e:
        first = e.errors()[0]
        raise ConfigError(f"frame config: {'.'.join(str(p) for p in first['loc']) or 'value'}: {first['msg']}") from None


def frame_encode(
    msg_json: Annotated[Path, typer.Argument(help="A keyframe message as JSON (an object, or a list of them).")],
    frame_size: Annotated[int, typer.Option("--frame-size", help="Bytes per modem frame.")] = 64,
    out: Annotated[Path, typer.Option("--out", "-o", help="Write the concatenated frames here.")] = Path("frames.bin"),
    key: Annotated[str | None, typer.Option("--key", envvar=KEY_ENV, help="Team key: authenticate frames (HMAC tag).")] = None,
    parity: Annotated[
        float | None,
        typer.Option("--parity", help="Reed-Solomon parity fragments per data fragment (default 1.0; 0 = plain frames)."),
    ] = None,
) -> None:
    """Fragment keyframe messages into fixed-size modem frames; the sequence is "seq" if given, else the keyframe index."""
    cfg = _frame_config(frame_size, key, parity)
    try:
        doc: Any = json.loads(msg_json.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise FrameError(f"{msg_json}: cannot read: {e}") from None
    except json.JSONDecodeError as e:
        raise FrameError(f"{msg_json}: not JSON: {e}") from None
    docs = doc if isinstance(doc, list) else [doc]
    frames: list[bytes] = []
    for d in docs:
        msg = message_from_json(d)
        seq = d.get("seq", msg.keyframe_index)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise FrameError(f"{msg_json}: seq must be an integer")
        frames += fragment(encode_message(msg), msg.robot_id, seq, cfg)
    out.write_bytes(b"".join(frames))
    typer.echo(
        json.dumps({"messages": len(docs), "frames": len(frames), "frame_size": frame_size, "bytes": frame_size * len(frames)})
    )


def frame_decode(
    frames_bin: Annotated[Path, typer.Argument(help="Concatenated modem frames.")],
    frame_size: Annotated[int | None, typer.Option("--frame-size", help="Bytes per frame (default: inferred).")] = None,
    key: Annotated[str | None, typer.Option("--key", envvar=KEY_ENV, help="Team key: reject frames without a valid tag.")] = None,
    cells: Annotated[
        bool, typer.Option("--cells/--base64", help="Print contacts as [range, beam] cells or as the base64 blob.")
    ] = True,
) -> None:
    """Reassemble frames and print each decoded message as one JSON line, then a {"summary": ...} line.

    Without --frame-size the size is inferred: the standard sizes 32..4096 and every size dividing the file
    length are tried, and the one under which most frames pass their CRC wins.
    """
    try:
        data = frames_bin.read_bytes()
    except OSError as e:
        raise FrameError(f"{frames_bin}: cannot read: {e}") from None
    size = frame_size if frame_size is not None else infer_frame_size(data) or FrameConfig().frame_size
    reasm = Reassembler(_frame_config(size, key))
    printed = 0
    for frame in split_frames(data, size):
        for robot, seq, body in reasm.feed(frame, 0.0):
            try:
                d = message_to_json(decode_message(body), cells=cells)
            except WaterlineError as e:
                typer.echo(f"waterline: robot {robot} seq {seq}: undecodable message: {e}", err=True)
                continue
            typer.echo(json.dumps({"seq": seq, **d}))
            printed += 1
    reasm.finish()
    summary = reasm.stats.summary()
    summary["messages"] = printed
    typer.echo(json.dumps({"summary": summary}))
