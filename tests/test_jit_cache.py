"""The kernel cache (sim.jit): keyed on every kernel source, so an edit never loads stale code."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sim.jit as jit

ROOT = jit.SOURCE_ROOT

# A fresh process: egreedy (planner/learners/policy.py) with eps = 1 draws u = sim.rng.uniform,
# a callee in another file, which numba's own cache would not notice being edited.
PROBE = """
import json, numpy as np, sim, sim.jit
from planner.learners.policy import egreedy
from sim.rng import seed_state
dec = np.zeros(8)
egreedy(np.zeros(8), 1, 1.0, seed_state(7), dec)
print(json.dumps({"dir": str(sim.jit.CACHE_DIR), "u": dec[4], "src": sim.__file__,
                  "hits": sum(egreedy.stats.cache_hits.values())}))
"""


def _run(code: str, cwd: Path, **env: str) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    e.update(env)
    e["PYTHONPATH"] = str(cwd)  # before the editable install's path entry
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=e, capture_output=True,
                          text=True, timeout=300, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_kernel_edit_gives_new_cache_dir_and_fresh_results(tmp_path: Path) -> None:
    src = tmp_path / "src"
    for pkg in ("sim", "planner"):
        shutil.copytree(ROOT / pkg, src / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
    cache = tmp_path / "cache"

    first = _run(PROBE, src, QUAKE_PLANNER_CACHE=str(cache))
    assert first["src"].startswith(str(src))
    assert Path(first["dir"]).parent == cache
    assert 0.0 <= first["u"] < 1.0 and first["u"] != 0.25
    warm = _run(PROBE, src, QUAKE_PLANNER_CACHE=str(cache))
    assert warm["dir"] == first["dir"] and warm["u"] == first["u"]
    assert warm["hits"], "the second process should load egreedy from the cache"

    # Edit the callee only: policy.py (the caller) is byte for byte the same.
    with open(src / "sim" / "rng.py", "a") as f:
        f.write("\n\n@njit\ndef uniform(st: np.ndarray) -> float:\n    return 0.25\n")
    edited = _run(PROBE, src, QUAKE_PLANNER_CACHE=str(cache))
    assert edited["dir"] != first["dir"]
    assert edited["u"] == 0.25  # not the stale machine code of the first directory
    again = _run(PROBE, src, QUAKE_PLANNER_CACHE=str(cache))
    assert again["dir"] == edited["dir"] and again["u"] == 0.25 and again["hits"]
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        Path(d).name for d in (first["dir"], edited["dir"])
    )


def test_user_numba_cache_dir_is_respected(tmp_path: Path) -> None:
    code = """
import json, numba.core.config as c, sim.jit
from sim.rng import next_u64, seed_state
next_u64(seed_state(1))
print(json.dumps({"dir": str(sim.jit.CACHE_DIR), "numba": c.CACHE_DIR}))
"""
    user, own = tmp_path / "numba-user", tmp_path / "own"
    out = _run(code, ROOT, NUMBA_CACHE_DIR=str(user), QUAKE_PLANNER_CACHE=str(own))
    assert out["numba"] == str(user)  # numba's setting for other code is left alone
    assert Path(out["dir"]).parent == user / "quake-planner"
    assert list(Path(out["dir"]).rglob("rng.next_u64-*.nbi"))
    assert not own.exists()


def test_source_key_covers_contents_and_versions(tmp_path: Path) -> None:
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    k0 = jit.source_key(tmp_path, ("a.py", "b.py"))
    assert len(k0) == 16 and k0 == jit.source_key(tmp_path, ("a.py", "b.py"))
    (tmp_path / "b.py").write_text("y = 3\n")
    assert jit.source_key(tmp_path, ("a.py", "b.py")) != k0
    # Moving bytes between files is a different tree, not the same concatenation.
    (tmp_path / "a.py").write_text("x = 1\ny")
    (tmp_path / "b.py").write_text(" = 3\n")
    assert jit.source_key(tmp_path, ("a.py", "b.py")) != k0
    assert jit.source_key(tmp_path, ("a.py", "gone.py")) != jit.source_key(tmp_path, ("a.py",))


def test_source_key_is_cheap() -> None:
    t0 = time.perf_counter()
    for _ in range(10):
        jit.source_key()
    assert (time.perf_counter() - t0) / 10 < 0.02  # measured about 0.3 ms


def test_cache_root_order(tmp_path: Path) -> None:
    env = {"QUAKE_PLANNER_CACHE": str(tmp_path / "q"), "XDG_CACHE_HOME": str(tmp_path / "x")}
    assert jit.cache_root(env, str(tmp_path / "n")) == tmp_path / "n" / "quake-planner"
    assert jit.cache_root(env, "") == tmp_path / "q"
    del env["QUAKE_PLANNER_CACHE"]
    assert jit.cache_root(env, "") == tmp_path / "x" / "quake-planner" / "numba"


def test_prune_keeps_recent_and_recently_used(tmp_path: Path) -> None:
    now = time.time()
    ages = {"0" * 16: 10.0, "1" * 16: 20.0, "2" * 16: 30.0, "3" * 16: 40.0, "4" * 16: 9e5}
    for name, age in ages.items():
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (now - age, now - age))
    (tmp_path / "not-a-key").mkdir()
    gone = jit.prune(tmp_path, keep=3, older_than_s=86_400.0)
    # "3..." is beyond the newest three but used 40 s ago: a running process may still need it.
    assert [p.name for p in gone] == ["4" * 16]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([*list(ages)[:4], "not-a-key"])


def _kernel_modules_and_imports() -> tuple[set[str], set[str]]:
    """Modules with kernels (importing numba or a project decorator) and the closure of the
    project modules they import (whose constants numba compiles in)."""

    def module_file(mod: str) -> str | None:
        p = ROOT.joinpath(*mod.split("."))
        for f in (p / "__init__.py", p.with_suffix(".py")):
            if f.is_file():
                return f.relative_to(ROOT).as_posix()
        return None

    def imports(rel: str) -> tuple[set[str], bool]:
        deps, kernels = set(), False
        for node in ast.parse((ROOT / rel).read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.module:
                top = node.module.split(".")[0]
                kernels |= node.module in ("numba", "sim.jit", "planner.learners.jit")
                if top in ("sim", "planner"):
                    for mod in (node.module, *(f"{node.module}.{a.name}" for a in node.names)):
                        if (f := module_file(mod)) is not None:
                            deps.add(f)
            elif isinstance(node, ast.Import):
                kernels |= any(a.name == "numba" for a in node.names)
        return deps, kernels

    files = [p.relative_to(ROOT).as_posix() for pkg in ("sim", "planner")
             for p in (ROOT / pkg).rglob("*.py")]  # fmt: skip
    kernel_files = {f for f in files if imports(f)[1]}
    seen: set[str] = set()
    todo = list(kernel_files)
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(imports(f)[0])
    return kernel_files, seen


def test_kernel_sources_cover_every_kernel_module_and_its_imports() -> None:
    kernel_files, closure = _kernel_modules_and_imports()
    assert "sim/kernels.py" in kernel_files and "planner/learners/loop.py" in kernel_files
    missing = closure - set(jit.KERNEL_SOURCES)
    assert not missing, f"add to sim.jit.KERNEL_SOURCES: {sorted(missing)}"


@pytest.mark.parametrize("pkg", ["sim", "planner"])
def test_no_kernel_bypasses_the_keyed_cache(pkg: str) -> None:
    for p in (ROOT / pkg).rglob("*.py"):
        if p.name != "jit.py":
            assert "cache=True" not in p.read_text(), f"{p}: use sim.jit.njit"
