"""NatNet frame parsing throughput, and a soak run of the parser against mutated packets.

Run: python benchmarks/bench_natnet.py            (throughput)
     python benchmarks/bench_natnet.py --soak 200000 [--seed 1]

Throughput: median time of ``parse_frame`` per packet for three frames (the twin's two balls; a studio
frame with 40 markers, 5 rigid bodies and a 20-bone skeleton; 1000 markers) in NatNet 3.0, 4.0 and 4.1.
As a baseline in the same process, an unchecked decoder reads the same labeled-marker records with one
``struct.iter_unpack`` at a known offset (what the data costs to read with no bounds checks and no
objects), and ``encode_frame`` is timed too. Ratios, not absolute times, compare across machines; the
share of a 360 Hz frame period (2.78 ms) is printed for scale.

Soak: parses N packets made from valid ones by random byte edits, truncations, insertions and count
overwrites (numpy Generator from ``--seed``); any exception other than NatNetError fails the run.
"""

from __future__ import annotations

import argparse
import struct
import sys
import time

import numpy as np
from timing import median_seconds

from jugglelib.tracking.natnet import (
    Frame,
    LabeledMarker,
    NatNetError,
    RigidBody,
    Skeleton,
    encode_frame,
    parse_frame,
)

VERSIONS = ((3, 0), (4, 0), (4, 1))
FRAME_PERIOD_360HZ = 1.0 / 360.0


def sample_frames(rng: np.random.Generator) -> dict[str, Frame]:
    def markers(n):
        return tuple(
            LabeledMarker(1000 + i, tuple(rng.uniform(-1, 2, 3).tolist()), 0.014, 0x12, 1e-4)
            for i in range(n)
        )

    def bodies(n, first=1):
        return tuple(
            RigidBody(first + i, tuple(rng.uniform(-1, 2, 3).tolist()), (0.0, 0.0, 0.0, 1.0), 2e-4, 1)
            for i in range(n)
        )

    return {
        "2 balls": Frame(7, labeled_markers=markers(2), timestamp=1.5),
        "studio": Frame(
            7,
            labeled_markers=markers(40),
            rigid_bodies=bodies(5),
            skeletons=(Skeleton(1, bodies(20, 100)),),
            timestamp=1.5,
        ),
        "1000 markers": Frame(7, labeled_markers=markers(1000), timestamp=1.5),
    }


def unchecked_markers(packet: bytes, offset: int, n: int) -> list:
    """The baseline: the labeled-marker records read with no checks and no objects."""
    return list(struct.iter_unpack("<i3ffHf", packet[offset : offset + 26 * n]))


def labeled_offset(frame: Frame, version) -> int:
    """Byte offset of the first labeled-marker record (from the packet without its markers)."""
    empty = encode_frame(
        Frame(frame.frame_number, rigid_bodies=frame.rigid_bodies, skeletons=frame.skeletons), version
    )
    suffix = 2 * (4 + (4 if version >= (4, 1) else 0)) + 40 + (8 if version >= (4, 1) else 0) + 2 + 4
    return len(empty) - suffix


def throughput() -> None:
    rng = np.random.default_rng(0)
    print(
        f"{'frame':>13} {'ver':>4} {'bytes':>6} {'parse us':>9} {'packets/s':>10} {'MB/s':>6} "
        f"{'x unchecked':>11} {'encode us':>9} {'% of 360Hz':>10}"
    )
    for name, frame in sample_frames(rng).items():
        for version in VERSIONS:
            packet = encode_frame(frame, version)
            assert parse_frame(packet, version) == parse_frame(encode_frame(frame, version), version)
            repeats = 2000 if len(packet) < 5000 else 200
            parse = median_seconds(lambda p=packet, v=version: parse_frame(p, v), repeats)
            offset = labeled_offset(frame, version)
            n = len(frame.labeled_markers)
            assert unchecked_markers(packet, offset, n)[0][0] == frame.labeled_markers[0].id
            base = median_seconds(lambda p=packet, o=offset, n=n: unchecked_markers(p, o, n), repeats)
            encode = median_seconds(lambda f=frame, v=version: encode_frame(f, v), repeats)
            print(
                f"{name:>13} {version[0]}.{version[1]:<2} {len(packet):6d} {parse * 1e6:9.1f} {1 / parse:10.0f} "
                f"{len(packet) / parse / 1e6:6.1f} {parse / base:11.1f} {encode * 1e6:9.1f} "
                f"{100 * parse / FRAME_PERIOD_360HZ:9.2f}%"
            )


def mutate(packet: bytes, rng: np.random.Generator) -> bytes:
    data = bytearray(packet)
    kind = rng.integers(4)
    if kind == 0:  # byte edits
        for at in rng.integers(0, len(data), rng.integers(1, 9)):
            data[at] = int(rng.integers(256))
    elif kind == 1:  # truncation
        del data[int(rng.integers(len(data))) :]
    elif kind == 2:  # insertion
        at = int(rng.integers(len(data) + 1))
        data[at:at] = rng.integers(0, 256, rng.integers(1, 9)).astype(np.uint8).tobytes()
    else:  # a 4-byte word (a count, a size, a float) overwritten with any i32
        at = 4 + 4 * int(rng.integers((len(data) - 4) // 4))
        struct.pack_into("<i", data, at, int(rng.integers(-(2**31), 2**31)))
    return bytes(data)


def soak(n: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    frames = sample_frames(rng)
    seeds = [
        (encode_frame(f, v), v) for f in list(frames.values())[:2] for v in ((3, 0), (3, 1), (4, 0), (4, 1))
    ]
    counts = {"parsed": 0, "NatNetError": 0}
    start = time.perf_counter()
    for i in range(n):
        packet, version = seeds[i % len(seeds)]
        data = mutate(packet, rng)
        try:
            parse_frame(data, version)
            counts["parsed"] += 1
        except NatNetError:
            counts["NatNetError"] += 1
        except Exception as exc:  # noqa: BLE001 - the point of the soak: nothing else may escape
            print(f"FAIL on case {i} (version {version}): {type(exc).__name__}: {exc}\n{data.hex()}")
            return 1
    elapsed = time.perf_counter() - start
    print(f"soak: {n} mutated packets in {elapsed:.1f} s ({n / elapsed:.0f}/s): {counts}, no other exception")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soak", type=int, default=0, help="number of mutated packets to parse")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    if args.soak:
        return soak(args.soak, args.seed)
    throughput()
    return 0


if __name__ == "__main__":
    sys.exit(main())
