"""The report ``hil replay`` prints: a clean count, or the first divergence decoded."""

from __future__ import annotations

from hil.protocols.canopen_decode import CanopenDecoder
from hil.recording.compare import ReplayResult


def _hex(data: bytes) -> str:
    return data.hex().upper()


def format_frame(can_id: int, data: bytes, decoder: CanopenDecoder | None) -> str:
    text = f"{can_id:03X}#{_hex(data)}"
    if decoder is not None:
        text = f"{text:<22} {decoder.describe(can_id, data)}"
    return text


def format_result(result: ReplayResult) -> str:
    """The report ``hil replay`` prints."""
    mode = (
        "stepped time: exact (same frames, same order, same virtual time)"
        if result.exact
        else f"real time: content and order within a window of ±{result.window_us} us"
    )
    side = "device" if result.against == "devices" else "host"
    lines = list(result.notes)
    if result.ok:
        lines.append(
            f"hil replay: OK against {result.against}: {result.compared} {side} frames "
            f"compared, {result.fed} recorded frames injected, "
            f"{result.frames_total} frames read; {mode}"
        )
        return "\n".join(lines)
    div = result.divergence
    exp = div.expected
    if exp is not None:
        where = (
            f"recorded frame #{exp.index} ({'device tx' if exp.direction == 'tx' else 'host'}"
            f" frame), t = {exp.t_us / 1e6:.6f} s, cycle {exp.cycle}"
        )
    elif div.context is not None:
        where = (
            f"an extra frame where the recording has none (near recorded frame "
            f"#{div.context.index}, t = {div.context.t_us / 1e6:.6f} s, cycle {div.cycle})"
        )
    else:
        where = "the start of the recording"
    lines.append(f"hil replay: DIVERGENCE against {result.against} at {where}: {div.reason}")
    decoder = result.decoder
    if exp is not None:
        lines.append(f"  CAN ID    0x{exp.can_id:03X}  {decoder.describe(exp.can_id, exp.data)}")
        lines.append(f"  expected  {format_frame(exp.can_id, exp.data, decoder)}")
    if div.got is not None:
        t, can_id, data = div.got
        when = f" at t = {t / 1e6:.6f} s" if t is not None else ""
        if exp is None or can_id != exp.can_id:
            lines.append(f"  got CAN ID 0x{can_id:03X}{when}")
        lines.append(f"  got       {format_frame(can_id, data, decoder)}")
        if exp is not None and can_id == exp.can_id and data != exp.data:
            diff = [
                k
                for k in range(max(len(data), len(exp.data)))
                if k >= len(data) or k >= len(exp.data) or data[k] != exp.data[k]
            ]
            lines.append(
                "  bytes     differ at offset "
                + ", ".join(
                    f"{k} (expected {exp.data[k : k + 1].hex().upper() or '--'}, got "
                    f"{data[k : k + 1].hex().upper() or '--'})"
                    for k in diff[:8]
                )
            )
    else:
        lines.append("  got       nothing")
    lines.append(f"  {div.compared} {side} frames matched before it; {mode}")
    return "\n".join(lines)
