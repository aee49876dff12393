"""The integrity check's reference values (PREFIX_integrity, c_runtime/ecogear_crc32.h): the
CRC-32 of the network's constant arrays as the generated weights file holds them, computed
from the very literals written there (what the compiler reads), in the file's order; and the
CRC-32 of the calibration page's initial values (--calibration)."""

from __future__ import annotations

import re
import struct
import zlib

from ..errors import EcogearError

_FLOAT = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?f")


def _floats(text: str | list[str]) -> list[float]:
    rows = text if isinstance(text, list) else [text]
    return [float(m.group()[:-1]) for row in rows for m in _FLOAT.finditer(row)]


def weight_regions(ctx: dict) -> list[tuple[str, list[float], int]]:
    """(array name, its values, its declared element count) in weights.c.j2's order."""
    p = ctx["prefix"]
    out = []
    for i, layer in enumerate(ctx["hidden"]):
        out.append((f"{p}_w{i}", _floats(layer["w_text"]), layer["w_size"]))
        if i == 0:
            out.append((f"{p}_gear_bias0", _floats(layer["gear_bias_text"]),
                        ctx["G"] * layer["n_pad"]))
        else:
            out.append((f"{p}_b{i}", _floats(layer["b_text"]), layer["n_pad"]))
    out.append((f"{p}_w_out", _floats(ctx["w_out_text"]), ctx["out_rows"] * ctx["last_in"]))
    out.append((f"{p}_b_out", _floats(ctx["b_out_text"]), ctx["out_rows"]))
    if ctx.get("has_b_first"):
        out.append((f"{p}_b_first", _floats(ctx["b_first_text"]), ctx["G"] * ctx["G"]))
    return out


def integrity_context(ctx: dict) -> dict:
    """crc_regions (the arrays PREFIX_integrity reads, in order) and weights_crc32 (their
    CRC-32 as a C literal), for a little-endian IEEE-754 target (every target here)."""
    crc = 0
    names = []
    for name, values, count in weight_regions(ctx):
        if len(values) != count:  # a short initialiser would be zero-filled by the compiler
            raise EcogearError(f"{name}: {len(values)} literals for {count} elements")
        crc = zlib.crc32(struct.pack(f"<{count}f", *values), crc)
        names.append(name)
    return {"crc_regions": names, "weights_crc32": f"0x{crc:08X}u"}


def calibration_crc32(fields: list[dict]) -> str:
    """The CRC-32 of the calibration page's fields before its crc32 word (each 4 bytes,
    little-endian: float32 or int32), as a C literal."""
    data = b"".join(struct.pack("<f" if f["float"] else "<i",
                                float(f["value"]) if f["float"] else int(f["value"]))
                    for f in fields)
    return f"0x{zlib.crc32(data):08X}u"
