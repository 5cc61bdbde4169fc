"""A first run that talks: one line while numba compiles the kernels, none once they are cached
(core/compiled.py's compilation_notice), nothing with --quiet. Each process gets a fresh
NUMBA_CACHE_DIR, so what it finds there is known."""
import os
import subprocess
import sys

from drake_etnmpc.core.compiled import COMPILING_NOTICE, compilation_notice

ARGS = ["simulate", "--controller", "geometric", "--duration", "0.05", "--no-replay"]


def run(cache_dir, out, *extra):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    p = subprocess.run([sys.executable, "-m", "drake_etnmpc", *ARGS, "--out", str(out), *extra], capture_output=True,
                       text=True, timeout=900, env=env)
    assert p.returncode == 0, p.stderr
    return p.stderr


def test_compiling_notice_once_on_a_cold_cache_and_never_on_a_warm_one(tmp_path):
    cache = tmp_path / "numba-cache"
    # A cold cache with --quiet: every kernel is compiled (the cache fills), and nothing is said.
    err = run(cache, tmp_path / "a", "--quiet")
    assert err.strip() == "", err
    cached = sorted(p.name for p in cache.rglob("*.nbi"))
    assert any("length_errors" in name for name in cached) and len(cached) >= 4, cached
    # One kernel's machine code gone: it is compiled again, and the notice says so once.
    for p in cache.rglob("*length_errors*"):
        p.unlink()
    err = run(cache, tmp_path / "b")
    assert err.count(COMPILING_NOTICE) == 1, err
    assert f"drake-etnmpc simulate: {COMPILING_NOTICE}" in err
    # Everything cached: no notice.
    err = run(cache, tmp_path / "c")
    assert COMPILING_NOTICE not in err and "compiling" not in err, err


def test_the_notice_listens_only_inside_its_block(monkeypatch):
    """The listener is numba's ``numba:compile`` event, installed for the block only: a
    compilation event inside says it once, outside nothing."""
    import numba.core.event as ev

    heard = []
    with compilation_notice(heard.append):
        for _ in range(2):
            with ev.trigger_event("numba:compile", data={}):
                pass
    with ev.trigger_event("numba:compile", data={}):
        pass
    assert heard == [COMPILING_NOTICE]
