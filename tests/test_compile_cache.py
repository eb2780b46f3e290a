"""`jaxmorph.enable_compilation_cache`: the per-user persistent compilation cache (issue 24).

Every check runs in a subprocess, so this process's JAX configuration is untouched, on a tiny
jitted function (not the demo).  The subprocess compiles with the compile-time threshold at 0 so
that even the tiny functions are written, and counts cache hits through `jax.monitoring`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Compiles a few tiny functions (sizes from argv) and prints what happened as JSON.
SCRIPT = r"""
import json, sys, warnings
import jax, jax.numpy as jnp
import jaxmorph
events = []
jax.monitoring.register_event_listener(lambda event, **kw: events.append(event))
args = json.loads(sys.argv[1])
folder = jaxmorph.enable_compilation_cache(args.get("path"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
values = []
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    for n in args["sizes"]:
        f = jax.jit(lambda x: jnp.sum(jnp.sin(x) * 2.0 + jnp.cumsum(x) ** 2))
        values.append(float(f(jnp.arange(n, dtype=jnp.float64))))
print(json.dumps({
    "folder": None if folder is None else str(folder),
    "jax_dir": jax.config.jax_compilation_cache_dir,
    "values": values,
    "hits": events.count("/jax/compilation_cache/cache_hits"),
    "warnings": [str(w.message) for w in caught],
}))
"""

SIZES = [3, 5, 8]


def expected(n):
    import numpy as np

    x = np.arange(n, dtype=float)
    return float(np.sum(np.sin(x) * 2.0 + np.cumsum(x) ** 2))


def environment(cache=None, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAXMORPH_CACHE", "JAX_COMPILATION"))}
    env["JAX_PLATFORMS"] = "cpu"
    if cache is not None:
        env["JAXMORPH_CACHE_DIR"] = str(cache)
    env.update(extra)
    return env


def start(env, cwd, sizes=SIZES, path=None):
    return subprocess.Popen([sys.executable, "-c", SCRIPT, json.dumps({"sizes": sizes, "path": path})],
                            cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc):
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def run(env, cwd, sizes=SIZES, path=None):
    return finish(start(env, cwd, sizes, path))


def entries(folder):
    return sorted(Path(folder).glob("*-cache"))


def check_values(result, sizes=SIZES):
    assert result["values"] == pytest.approx([expected(n) for n in sizes], rel=1e-12)


def test_env_folder_is_created_filled_and_reused(tmp_path):
    cache, work = tmp_path / "cache", tmp_path / "work"
    work.mkdir()
    first = run(environment(cache), work)
    folder = Path(first["folder"])
    assert folder.parent == cache and folder.name.startswith("jax-")
    assert first["jax_dir"] == str(folder)
    check_values(first)
    assert first["hits"] == 0 and len(entries(folder)) >= len(SIZES)
    assert not list(folder.glob(".tmp-*"))  # temporaries renamed into place
    assert not list(work.iterdir())  # nothing in the working folder

    second = run(environment(cache), work)
    check_values(second)
    assert second["hits"] >= len(SIZES) and not second["warnings"]


def test_off(tmp_path):
    cache = tmp_path / "cache"
    result = run(environment(cache="OFF"), tmp_path, path=str(cache))  # off wins over a path
    assert result["folder"] is None and result["jax_dir"] is None
    check_values(result)
    assert not cache.exists() and not list(tmp_path.iterdir())


# The command line in one process: a relative folder is an error (exit 2), --no-cache leaves the
# cache off, and without it every sub-command switches the cache on before running.
CLI = r"""
import json, os, sys
import jax
from jaxmorph.cli import main
case = os.path.join(os.getcwd(), "missing.toml")
os.environ["JAXMORPH_CACHE_DIR"] = "relative"
codes = [main(["morph", case, "--quiet"])]
os.environ["JAXMORPH_CACHE_DIR"] = sys.argv[1]
codes.append(main(["morph", case, "--quiet", "--no-cache"]))
dirs = [jax.config.jax_compilation_cache_dir]
codes.append(main(["morph", case, "--quiet"]))
dirs.append(jax.config.jax_compilation_cache_dir)
print(json.dumps({"codes": codes, "dirs": dirs}))
"""


def test_cli_switches_it_on_unless_no_cache(tmp_path):
    cache = tmp_path / "cache"
    proc = subprocess.run([sys.executable, "-c", CLI, str(cache)], cwd=tmp_path, env=environment(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["codes"] == [2, 2, 2]  # the case file is missing
    assert "JAXMORPH_CACHE_DIR: the compilation cache folder must be an absolute path" in proc.stderr
    assert result["dirs"][0] is None
    assert Path(result["dirs"][1]).parent == cache and Path(result["dirs"][1]).is_dir()


def test_folder_resolution(monkeypatch, tmp_path):
    # _resolve only reads the environment (this process's JAX configuration is untouched)
    from jaxmorph._compile_cache import _resolve, default_cache_dir

    monkeypatch.delenv("JAXMORPH_CACHE_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    default = default_cache_dir()
    assert _resolve(None) == default and default.is_absolute() and "jaxmorph" in default.parts
    assert not default.is_relative_to(tmp_path)
    assert _resolve("~/somewhere") == Path.home() / "somewhere"
    for relative in ("cache", "./cache", "../cache"):
        with pytest.raises(ValueError, match="path: .* absolute"):
            _resolve(relative)
        monkeypatch.setenv("JAXMORPH_CACHE_DIR", relative)
        with pytest.raises(ValueError, match="JAXMORPH_CACHE_DIR: .* absolute"):
            _resolve(None)
    monkeypatch.setenv("JAXMORPH_CACHE_DIR", str(tmp_path / "env"))
    assert _resolve(None) == tmp_path / "env"
    assert _resolve(tmp_path / "arg") == tmp_path / "arg"  # an explicit path wins over the variable
    for off in ("off", "Off", "0", "none"):
        monkeypatch.setenv("JAXMORPH_CACHE_DIR", off)
        assert _resolve(None) is None and _resolve(tmp_path / "arg") is None
    monkeypatch.setenv("JAXMORPH_CACHE_DIR", "")
    assert _resolve(None) == default


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="XDG_CACHE_HOME moves the default on Linux")
def test_default_folder_in_use(tmp_path):
    xdg, work = tmp_path / "xdg", tmp_path / "work"
    work.mkdir()
    result = run(environment(XDG_CACHE_HOME=str(xdg)), work)
    check_values(result)
    assert Path(result["folder"]).parent == xdg / "jaxmorph"
    assert entries(result["folder"]) and not list(work.iterdir())


def test_truncated_and_corrupt_entries_are_recompiled_and_rewritten(tmp_path):
    cache = tmp_path / "cache"
    folder = Path(run(environment(cache), tmp_path)["folder"])
    files = entries(folder)
    whole = {p: p.read_bytes() for p in files}
    for k, p in enumerate(files):  # truncated, emptied, or bytes flipped in the middle
        data = whole[p]
        if k % 3 == 0:
            p.write_bytes(data[: len(data) // 2])
        elif k % 3 == 1:
            p.write_bytes(b"")
        else:
            mid = len(data) // 2
            p.write_bytes(data[:mid] + bytes(b ^ 0xFF for b in data[mid:mid + 16]) + data[mid + 16:])
    result = run(environment(cache), tmp_path)
    check_values(result)
    assert all("persistent compilation cache" in w for w in result["warnings"])  # a warning at most
    assert all(p.read_bytes() != b"" for p in files)
    again = run(environment(cache), tmp_path)  # each bad entry was compiled again and replaced
    check_values(again)
    assert again["hits"] >= len(SIZES) and not again["warnings"]


def test_two_processes_at_once(tmp_path):
    cache = tmp_path / "cache"
    sizes = list(range(2, 26))  # 24 compiles each, the same ones: writes of the same keys race
    procs = [start(environment(cache), tmp_path, sizes) for _ in range(2)]
    results = [finish(p) for p in procs]
    for result in results:
        check_values(result, sizes)
        assert not result["warnings"]
    folder = Path(results[0]["folder"])
    assert not list(folder.glob(".tmp-*"))
    third = run(environment(cache), tmp_path, sizes)
    check_values(third, sizes)
    assert third["hits"] >= len(sizes) and not third["warnings"]
