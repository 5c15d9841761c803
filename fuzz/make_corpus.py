"""Write the seed corpus, fuzz/corpus/<target>/, from real traffic (generated, never committed).

The mock (``sim.sitl``) flies a short mission against a pymavlink client on a manual clock:
the client's frames (heartbeat, arm, takeoff, setpoints, mode, parameters, stream requests)
seed the mock's targets, the mock's outgoing datagrams seed the bridge's, both directions
together make a short real ``.tlog``; signed variants use :data:`fuzz.targets.FUZZ_KEY`. The
file targets get the shipped missions, a small real knowledge base and a real checkpoint.

``python -m fuzz.make_corpus [--out fuzz/corpus]``
"""

from __future__ import annotations

import argparse
import hashlib
import io
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fuzz import targets as T

HERE = Path(__file__).resolve().parent


def _client(signed: bool) -> Any:
    mav = T.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if signed:
        mav.signing.secret_key = T.FUZZ_KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = T.sg.now_units(T.FUZZ_WALL)
    return mav


def traffic(signed: bool = False) -> tuple[list[bytes], list[bytes]]:
    """``(client_frames, mock_datagrams)`` of a short takeoff-and-move exchange."""
    from sim.sitl.testing import Harness

    h = Harness(
        T.GRID,
        T.GEO,
        flavour="px4",
        signing_key=T.FUZZ_KEY if signed else None,
        wall_clock=lambda: T.FUZZ_WALL,
    )
    mav = _client(signed)
    msgs = [
        mav.heartbeat_encode(6, 8, 0, 0, 4),
        mav.command_long_encode(1, 1, 511, 0, 32, 100000, 0, 0, 0, 0, 0),  # message interval
        mav.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0),  # request HOME_POSITION
        mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1),
        mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.0, 9),
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDF8, 0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),  # offboard mode
        mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),  # arm
        mav.command_long_encode(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),  # takeoff
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDF8, 10, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mav.set_mode_encode(1, 1, 0),
        mav.command_long_encode(1, 1, 20, 0, 0, 0, 0, 0, 0, 0, 0),  # RTL
    ]
    client: list[bytes] = []
    datagrams: list[bytes] = []
    for m in msgs:
        frame = bytes(m.pack(mav))
        client.append(frame)
        h.ap.receive(frame, ("127.0.0.1", 40000), h.t)
        h.advance(0.3, step=0.05)
        box, h.ap.outbox = h.ap.outbox, []
        # the server bundles what is due for one peer into one datagram; a few frames each
        for i in range(0, len(box), 4):
            datagrams.append(b"".join(f for f, _ in box[i : i + 4]))
    return client, datagrams


def _write(out: Path, name: str, seeds: list[bytes]) -> int:
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    for s in seeds:
        (d / hashlib.sha1(s).hexdigest()).write_bytes(s)
    return len(seeds)


def seeds() -> dict[str, list[bytes]]:
    """Seed inputs per target (each a few hundred bytes to a few kB)."""
    client, mock_dgrams = traffic(False)
    sclient, smock_dgrams = traffic(True)
    stream = b"".join(mock_dgrams[:20])
    cuts = [stream[i : i + 97] for i in range(0, len(stream), 97)]  # frames split across reads
    tl = io.BytesIO()
    t_us = 1_750_000_000_000_000
    with T.TlogWriter(T._scratch("seed.tlog")) as w:
        for i, f in enumerate(client):
            w.write(f, t_us + i * 300_000)
        for i, dg in enumerate(mock_dgrams[:30]):
            for fr in T.parse_frames(dg):
                w.write(fr.raw, t_us + i * 100_000 + 1000)
    tl.write(T._scratch("seed.tlog").read_bytes())
    tlog = tl.getvalue()

    missions = [p.read_bytes() for p in sorted((T.ROOT / "missions").glob("*.yaml"))]
    T._scratch("kb").mkdir(exist_ok=True)
    arrays = T.small_kb_arrays()
    compressed = T._scratch("seed-kb.npz").read_bytes()
    plain = io.BytesIO()
    np.savez(plain, **arrays)  # stored, not deflated: mutations reach the arrays themselves
    snap = {
        "state": {
            "q": np.arange(12, dtype=np.float64).reshape(3, 4) / 7.0,
            "rng": np.array([1, 2**63, 3, 4], dtype=np.uint64),
            "seg": [1, 2, 3],
            "best": [2.0, [0, 1]],
            "done": False,
            "none": None,
        }
    }
    ckpt = T.ck.dumps(snap, 7)
    rng = np.random.default_rng(0)
    noise = [rng.bytes(int(n)) for n in (16, 64, 256)]
    return {
        "bridge_datagram": [T.pack_chunks(mock_dgrams[i : i + 6]) for i in (0, 6, 12, 18)],
        "bridge_stream": [T.pack_chunks(cuts[:12]), T.pack_chunks(cuts[12:24])],
        "bridge_signed": [T.pack_chunks(smock_dgrams[i : i + 6]) for i in (0, 6)]
        + [T.pack_chunks(mock_dgrams[:4])],
        "fastdecode_differential": [T.pack_chunks(mock_dgrams[i : i + 6]) for i in (0, 6)]
        + [T.pack_chunks(client)],
        "mock_datagram": [T.pack_chunks(client, c) for c in (0, 1, 2, 3)],
        "mock_signed": [T.pack_chunks(sclient, 0), T.pack_chunks(sclient, 1)],
        "mock_codec": client[:6] + mock_dgrams[:6] + smock_dgrams[:3],
        "tlog": [tlog, tlog[:-7]],
        "mission_file": missions,
        "mission_values": noise,
        "knowledge_file": [compressed, plain.getvalue()],
        "knowledge_arrays": noise,
        "checkpoint": [ckpt],
        "checkpoint_resealed": [ckpt],
    }


def make_corpus(out: Path, only: list[str] | None = None) -> dict[str, int]:
    """Write the seeds of ``only`` (default: every target) under ``out``; counts per target."""
    return {n: _write(out, n, s) for n, s in seeds().items() if only is None or n in only}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "corpus")
    args = ap.parse_args(argv)
    for name, n in make_corpus(args.out).items():
        print(f"{name}: {n} seeds", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
