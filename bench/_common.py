"""Helpers shared by the benchmarks (not part of the test suite)."""

from __future__ import annotations

import random
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def write_encoder_log(path: Path, nframes: int, other_ratio: float = 0.3, seed: int = 1) -> int:
    """A candump -L log of ``nframes`` frames: WHEEL_ENCODERS at 100 Hz plus other IDs.

    Returns the number of WHEEL_ENCODERS frames.
    """
    rng = random.Random(seed)
    n_fb = round(nframes * (1 - other_ratio))
    n_other = nframes - n_fb
    # other IDs at random moments between feedback frames
    other_at = sorted(rng.randrange(n_fb) for _ in range(n_other))
    t = 1_765_500_000_000_000
    cl = cr = 2**31 - 3_000_000
    vl = vr = 50.0
    k = 0
    ids = ("0C1", "2A0", "3F5", "7DF", "123", "18FEF100")
    with open(path, "w", encoding="ascii", newline="\n") as f:
        out = []
        for i in range(n_fb):
            vl = max(-90.0, min(90.0, vl + rng.uniform(-3, 3)))
            vr = max(-90.0, min(90.0, vr + rng.uniform(-3, 3)))
            cl += round(vl)
            cr += round(vr)
            t += 10_000
            lv = cl & 0xFFFFFFFF
            rv = cr & 0xFFFFFFFF
            out.append(
                f"({t // 1_000_000}.{t % 1_000_000:06d}) can0 100#"
                f"{lv.to_bytes(4, 'little').hex().upper()}"
                f"{rv.to_bytes(4, 'little').hex().upper()}\n"
            )
            while k < n_other and other_at[k] == i:
                ot = t + 1000 + k % 7000
                ident = ids[k % len(ids)]
                out.append(
                    f"({ot // 1_000_000}.{ot % 1_000_000:06d}) can0 {ident}#"
                    f"{(k * 2654435761 & 0xFFFFFFFFFFFFFFFF):016X}\n"
                )
                k += 1
            if len(out) > 100_000:
                f.write("".join(out))
                out = []
        f.write("".join(out))
    return n_fb
