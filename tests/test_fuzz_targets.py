"""The fuzz targets (fuzz/targets.py) on a bounded, deterministic budget, without atheris: each
gets its seed corpus (real traffic of the mock and the bridge, a real .tlog, the shipped
missions, a real knowledge base and checkpoint) plus a few hundred random, truncated and
bit-flipped inputs, and must not crash. And the runner's result parsing must report a
crashing target as a crash, so `python -m fuzz.run` can fail (docs/FUZZING.md)."""

from __future__ import annotations

import importlib.util
import random
from pathlib import Path

import pytest

from fuzz import run as fuzz_run
from fuzz.make_corpus import seeds
from fuzz.targets import KNOWN_BUGS, TARGETS, is_known_bug, pack_chunks, reseal, split_chunks

SEEDS = seeds()
# the mock ticks its whole state machine per datagram: fewer inputs keep this file fast
BUDGET = {"mock_datagram": 60, "mock_signed": 60}
FUZZ_DIR = Path(__file__).resolve().parent.parent / "fuzz"
# saved inputs are named "<target>-<what it raised>-<line>...": open ones in fuzz/crashes/,
# fixed ones kept in fuzz/regressions/ so the bug stays fixed
CRASHES = sorted(p for p in (FUZZ_DIR / "crashes").iterdir() if p.name.split("-")[0] in TARGETS)
REGRESSIONS = sorted((FUZZ_DIR / "regressions").iterdir())


def mutants(seed_inputs: list[bytes], n: int, rnd: random.Random) -> list[bytes]:
    """Plain random bytes, truncations, bit flips, byte overwrites and splices of the seeds."""
    out = []
    for i in range(n):
        base = bytearray(rnd.choice(seed_inputs)) if seed_inputs else bytearray()
        kind = i % 5
        if kind == 0 or not base:
            out.append(rnd.randbytes(rnd.randrange(0, 300)))
        elif kind == 1:
            out.append(bytes(base[: rnd.randrange(0, len(base) + 1)]))
        elif kind == 2:
            for _ in range(rnd.randrange(1, 8)):
                j = rnd.randrange(len(base))
                base[j] ^= 1 << rnd.randrange(8)
            out.append(bytes(base))
        elif kind == 3:
            for _ in range(rnd.randrange(1, 4)):
                base[rnd.randrange(len(base))] = rnd.choice((0, 0xFF, 0xFD, 0xFE, 0x7F, 0x80))
            out.append(bytes(base))
        else:
            a, b = sorted(rnd.randrange(len(base) + 1) for _ in range(2))
            out.append(bytes(base[:a] + rnd.randbytes(rnd.randrange(0, 20)) + base[b:]))
    return out


@pytest.mark.parametrize("name", list(TARGETS))
def test_target_survives_seeds_and_mutations(name: str) -> None:
    fn = TARGETS[name]
    corpus = SEEDS[name]
    assert corpus, "every target has seeds"
    rnd = random.Random(f"fuzz-{name}")
    known: list[str] = []
    for data in corpus + mutants(corpus, BUDGET.get(name, 300), rnd):
        try:
            fn(data)
        except Exception as exc:
            if is_known_bug(name, exc):  # reported in fuzz/crashes/, not ours to fix
                known.append(repr(exc))
                continue
            raise AssertionError(f"{name} crashed on {data!r}: {exc!r}") from exc
    if known:
        pytest.xfail(f"{len(known)} known crashes (fuzz/crashes/README.md), e.g. {known[0]}")


def test_open_reproducers_are_known_bugs() -> None:
    """Each open reproducer (fuzz/crashes/) still crashes as its KNOWN_BUGS entry says, or it
    is fixed: then move it to fuzz/regressions/ and drop the entry."""
    fixed = []
    for path in CRASHES:
        target = path.name.split("-")[0]
        try:
            TARGETS[target](path.read_bytes())
        except Exception as exc:
            assert is_known_bug(target, exc), (path.name, repr(exc))
        else:
            fixed.append(path.name)
    assert not fixed, f"fixed: move to fuzz/regressions/ and drop from KNOWN_BUGS: {fixed}"


@pytest.mark.parametrize("path", REGRESSIONS, ids=[p.name for p in REGRESSIONS])
def test_fixed_crashes_stay_fixed(path: Path) -> None:
    """The fuzzer's past crashes (knowledge bases, checkpoints, missions): a clean one-line
    error now, never a traceback."""
    TARGETS[path.name.split("-")[0]](path.read_bytes())


# the file targets whose reported crashes are fixed: no known bugs left, so a crash on their
# seeds or mutants fails test_target_survives_seeds_and_mutations (must pass, never xfail)
FIXED = ("knowledge_file", "knowledge_arrays", "checkpoint", "checkpoint_resealed",
         "mission_file", "mission_values")  # fmt: skip


@pytest.mark.parametrize("name", FIXED)
def test_fixed_targets_have_no_known_bugs(name: str) -> None:
    assert name in TARGETS and not KNOWN_BUGS.get(name), KNOWN_BUGS.get(name)


def test_chunk_framing_round_trips() -> None:
    chunks = [b"", b"\xfd" * 300, b"abc"]
    assert split_chunks(pack_chunks(chunks, 5)) == (5, chunks)
    assert split_chunks(b"") == (0, [])
    assert split_chunks(b"\x01\xff\xff") == (1, [b""])  # a length past the end: what is left


def test_reseal_reaches_the_body_decoder() -> None:
    ck = SEEDS["checkpoint"][0]
    damaged = ck[:-3] + b"xyz"
    assert reseal(damaged) != damaged
    TARGETS["checkpoint"](reseal(damaged))  # a clean UserError ("damaged body"), no crash


CANNED_CRASH = """\
INFO: Seed: 1
#2\tINITED cov: 3 ft: 3 corp: 1/1b exec/s: 0 rss: 40Mb
 === Uncaught Python exception: ===
RuntimeError: boom
Traceback (most recent call last):
  File "x.py", line 1, in f
==1== ERROR: libFuzzer: fuzz target exited
MS: 1 ChangeByte-; base unit: 0
artifact_prefix='r/'; Test unit written to r/crash-0123abcd
stat::number_of_executed_units: 17
"""

CANNED_CLEAN = """\
#2\tINITED cov: 10 ft: 11 corp: 2/30b exec/s: 0 rss: 40Mb
#4096\tpulse  cov: 40 ft: 52 corp: 9/300b lim: 43 exec/s: 2048 rss: 41Mb
#5000\tDONE   cov: 41 ft: 55 corp: 9/300b lim: 48 exec/s: 2500 rss: 41Mb
Done 5000 runs in 2 second(s)
stat::number_of_executed_units: 5000
"""


def test_result_parsing_reports_crashes_and_counts() -> None:
    bad = fuzz_run.parse_libfuzzer(CANNED_CRASH, 1)
    assert bad["crashes"] == 1 and bad["inputs"] == 17
    assert bad["reproducers"] == ["r/crash-0123abcd"]
    good = fuzz_run.parse_libfuzzer(CANNED_CLEAN, 0)
    assert good == {
        "inputs": 5000,
        "crashes": 0,
        "cov": 41,
        "ft": 55,
        "reproducers": [],
        "returncode": 0,
    }
    # a child that died without libFuzzer's report (import error, signal) is a crash too
    assert fuzz_run.parse_libfuzzer("Traceback ...\nImportError: x\n", 1)["crashes"] == 1


@pytest.mark.skipif(importlib.util.find_spec("atheris") is None, reason="atheris not installed")
def test_runner_reports_a_broken_target_as_a_crash(tmp_path: Path) -> None:
    res = fuzz_run.run_target(fuzz_run.SELFTEST, tmp_path, runs=20000, seed=1)
    assert res["crashes"] == 1, res
    assert res["reproducers"] and Path(res["reproducers"][0]).is_file()
    assert "deliberate crash" in res["traceback"]
    assert fuzz_run.reproduce(fuzz_run.SELFTEST, Path(res["reproducers"][0])) == 1


@pytest.mark.skipif(importlib.util.find_spec("atheris") is None, reason="atheris not installed")
def test_runner_fuzzes_a_real_target_cleanly(tmp_path: Path) -> None:
    seeds_dir = tmp_path / "seeds"
    seeds_dir.mkdir()
    for i, s in enumerate(SEEDS["checkpoint"]):
        (seeds_dir / f"s{i}").write_bytes(s)
    res = fuzz_run.run_target("checkpoint", tmp_path / "w", runs=500, seed=1, corpus=seeds_dir)
    assert res["crashes"] == 0 and res["inputs"] == 500, res
    assert res["cov"] and res["cov"] > 0  # instrumented: libFuzzer sees coverage
