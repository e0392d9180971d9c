#!/usr/bin/env python3
"""Checks .cine files that the kovacs-cine writer produced with two readers it did not write:
pycine (`pycine-lite`, the current ottomatic-io/pycine code; pycine 0.3.2, the last `pycine`
release, predates its 8-bit and packed 12-bit paths) and pims (`pims.Cine`).

    python3 scripts/check_cine_readers.py CLIP.json [CLIP.json ...]

Each CLIP.json (drivers/cine/tests/third_party.rs writes them) names its .cine file, what the
file should say (size, frame count, frame rate, trigger time, time stamps, BlackLevel,
WhiteLevel, RealBPP) and two dumps, little-endian uint16, frames x rows (top row first) x
columns: `stored`, the samples as written, and `levels`, the samples kovacs-cine maps by the
levels (absent for packed 10-bit, which it does not map).

What each reader can read, and so what is checked:
- pycine: the header fields, the levels and RealBPP, and every pixel of every frame as it
  returns them. For 8/16-bit and packed 12-bit images it maps BlackLevel..WhiteLevel onto
  0..2^RealBPP-1: that must equal `levels`. Packed 10-bit images it takes for a camera's
  companded codes and shows through its linearisation table (`linLUT`) and the fixed range
  64..4064: that must equal the same table and range applied to `stored`. For packed images
  its own unpacking (`unpack_10bit`, `unpack_12bit`) of each image's bytes must give `stored`.
  It reads no time blocks, so time stamps are not checked with it.
- pims: size, frame count, frame rate, trigger time, every frame's time stamp, BlackLevel,
  WhiteLevel and RealBPP from its SETUP, and every pixel as stored (it applies no levels).
Neither reads a negative biHeight (top-down 8/16-bit) nor a non-empty annotation reliably, so
the clips have neither.

Fails (exit 1) on any difference, exit 2 on bad arguments or a missing package. Prints what it
checked.
"""

import json
import os
import struct
import sys
import time
from pathlib import Path

# pims turns time stamps into local datetimes; in UTC they turn back into the same seconds.
os.environ["TZ"] = "UTC"
time.tzset()

try:
    import numpy as np
    import pims
    from pycine.file import read_header
    from pycine.linLUT import linLUT
    from pycine.raw import read_frames, unpack_10bit, unpack_12bit
except ImportError as e:
    print(f"check_cine_readers: {e} (install scripts/requirements-test.txt)", file=sys.stderr)
    sys.exit(2)

BI_PACKED, BI_PACKED_12L = 256, 1024


class Checks:
    def __init__(self, name):
        self.name = name
        self.problems = []
        self.count = 0

    def eq(self, what, got, want):
        self.count += 1
        if got != want:
            self.problems.append(f"{self.name}: {what}: {got!r}, expected {want!r}")

    def pixels(self, what, got, want):
        self.count += 1
        got = np.asarray(got)
        if got.shape != want.shape:
            self.problems.append(f"{self.name}: {what}: shape {got.shape}, expected {want.shape}")
            return
        bad = np.argwhere(got != want)
        if len(bad):
            y, x = bad[0]
            self.problems.append(
                f"{self.name}: {what}: {len(bad)} pixels differ, first at (x={x}, y={y}): "
                f"{got[y, x]}, expected {want[y, x]}"
            )


def dump(meta, base, key):
    shape = (meta["frames"], meta["height"], meta["width"])
    return np.fromfile(base / meta[key], dtype="<u2").reshape(shape)


def image_bytes(path, offsets):
    """Each image's pixel bytes, found as pycine's frame_reader finds them."""
    out = []
    with open(path, "rb") as f:
        for off in offsets:
            f.seek(off)
            ann = struct.unpack("<I", f.read(4))[0]
            f.seek(off + ann - 4)
            size = struct.unpack("<I", f.read(4))[0]
            out.append(f.read(size))
    return out


def check_pycine(c, meta, cine, stored, levels):
    h = read_header(str(cine))
    cfh, bih, setup = h["cinefileheader"], h["bitmapinfoheader"], h["setup"]
    c.eq("pycine biWidth", bih.biWidth, meta["width"])
    c.eq("pycine biHeight", bih.biHeight, meta["height"])
    c.eq("pycine ImageCount", cfh.ImageCount, meta["frames"])
    c.eq("pycine FrameRate", setup.FrameRate, meta["frame_rate"])
    c.eq("pycine TriggerTime.seconds", cfh.TriggerTime.seconds, meta["trigger_seconds"])
    c.eq("pycine TriggerTime.fractions", cfh.TriggerTime.fractions, meta["trigger_fractions"])
    c.eq("pycine BlackLevel", setup.BlackLevel, meta["black_level"])
    c.eq("pycine WhiteLevel", setup.WhiteLevel, meta["white_level"])
    c.eq("pycine RealBPP", setup.RealBPP, meta["real_bpp"])

    if bih.biCompression == BI_PACKED:
        shown = np.interp(linLUT[stored], [64, 4064], [0, 2**12 - 1]).astype(np.uint16)
    else:
        shown = levels
    frames, _, _ = read_frames(str(cine))
    n = 0
    for k, img in enumerate(frames):
        c.pixels(f"pycine frame {k}", img, shown[k])
        n += 1
    c.eq("pycine frames read", n, meta["frames"])

    unpack = {BI_PACKED: unpack_10bit, BI_PACKED_12L: unpack_12bit}.get(bih.biCompression)
    if unpack is not None:
        for k, data in enumerate(image_bytes(cine, h["pImage"])):
            got = unpack(data, meta["width"], meta["height"])
            c.pixels(f"pycine unpacked codes of frame {k}", got, stored[k])


def check_pims(c, meta, cine, stored):
    v = pims.Cine(str(cine))
    try:
        c.eq("pims frame_shape", tuple(v.frame_shape), (meta["width"], meta["height"]))
        c.eq("pims len", len(v), meta["frames"])
        c.eq("pims frame_rate", v.frame_rate, meta["frame_rate"])
        tt = v.trigger_time
        c.eq("pims trigger seconds", round(tt["datetime"].timestamp()), meta["trigger_seconds"])
        c.eq("pims trigger fraction", tt["second_fraction"], meta["trigger_fractions"] / 2**32)
        for k, (dt, frac) in enumerate(v.frame_time_stamps):
            secs, fractions = meta["times"][k]
            c.eq(f"pims time stamp {k}", (round(dt.timestamp()), frac), (secs, fractions / 2**32))
        c.eq("pims time stamps", len(v.frame_time_stamps), meta["frames"])
        s = v.setup_fields_dict
        c.eq("pims black_level", s.get("black_level"), meta["black_level"])
        c.eq("pims white_level", s.get("white_level"), meta["white_level"])
        c.eq("pims real_bpp", s.get("real_bpp"), meta["real_bpp"])
        for k in range(len(v)):
            c.pixels(f"pims frame {k}", v.get_frame(k), stored[k])
    finally:
        v.close()


def main(argv):
    if not argv:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    problems, total = [], 0
    for arg in argv:
        path = Path(arg)
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            print(f"check_cine_readers: {path}: {e}", file=sys.stderr)
            return 2
        base = path.parent
        cine = base / meta["cine"]
        stored = dump(meta, base, "stored")
        levels = dump(meta, base, "levels") if meta.get("levels") else None
        c = Checks(meta["cine"])
        for reader, check in [
            ("pycine", lambda: check_pycine(c, meta, cine, stored, levels)),
            ("pims", lambda: check_pims(c, meta, cine, stored)),
        ]:
            try:
                check()
            except Exception as e:  # a reader that cannot open the file fails the check
                c.problems.append(f"{meta['cine']}: {reader} failed: {type(e).__name__}: {e}")
        print(
            f"check_cine_readers: {meta['cine']}: {meta['width']}x{meta['height']}, "
            f"{meta['frames']} frames, {meta['sample_bits']}-bit"
            f"{' packed' if meta['packed'] else ''}: {c.count} checks, "
            f"{len(c.problems)} failed"
        )
        problems += c.problems
        total += c.count
    for p in problems[:20]:
        print(f"check_cine_readers: FAIL: {p}", file=sys.stderr)
    if len(problems) > 20:
        print(f"check_cine_readers: ... and {len(problems) - 20} more", file=sys.stderr)
    print(f"check_cine_readers: {total - len(problems)} of {total} checks passed")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
