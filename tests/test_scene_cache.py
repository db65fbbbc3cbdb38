"""The compiled-scene cache stays under its size cap, evicting the least recently used."""

from __future__ import annotations

import os

import mujoco
import pytest

from gpg_mujoco.sim import scene
from gpg_mujoco.sim.config import ConfigError, WorldConfig


def arena(n: int) -> WorldConfig:
    return WorldConfig(n_robots=n, sense_robots=0, sense_goals=1, sense_obstacles=0, degree=0)


@pytest.fixture
def tiny_cache(tmp_path, monkeypatch):
    """Scenes of 3+ robots go through a cache in tmp_path (a 3-robot MJB is ~12 kB)."""
    monkeypatch.setenv("GPG_MUJOCO_CACHE", str(tmp_path))
    monkeypatch.setattr(scene, "DISK_CACHE_MIN_ROBOTS", 3)
    return tmp_path


def entry(n: int):
    return scene._cache_path(scene._physics_key(arena(n)))


def test_cache_keeps_the_recently_used_scenes_within_the_cap(tiny_cache, monkeypatch):
    (tiny_cache / "notes.txt").write_text("not the cache's")  # never counted or deleted
    monkeypatch.setenv("GPG_MUJOCO_CACHE_MAX_MB", "1")
    scene._compile(arena(3))
    scene._compile(arena(4))
    a, b = entry(3), entry(4)
    assert a.exists() and b.exists()
    os.utime(a, (1e9, 1e9))      # a is the older entry ...
    os.utime(b, (1e9 + 1, 1e9 + 1))
    build = scene.build_spec
    monkeypatch.setattr(scene, "build_spec", lambda c: pytest.fail("rebuilt a cached scene"))
    assert isinstance(scene._compile(arena(3)), mujoco.MjModel)  # ... but was loaded last
    monkeypatch.setattr(scene, "build_spec", build)
    # room for a and b and 16 kB: the 5-robot scene (~19 kB) does not fit beside both, so
    # writing it evicts b, the least recently used
    cap = a.stat().st_size + entry(4).stat().st_size + 16_000
    monkeypatch.setenv("GPG_MUJOCO_CACHE_MAX_MB", str(cap / 2**20))
    scene._compile(arena(5))
    assert a.exists() and not b.exists() and entry(5).exists()
    assert sum(f.stat().st_size for f in tiny_cache.glob("disks_*")) <= cap
    assert (tiny_cache / "notes.txt").exists()
    # a scene larger than the whole cap is not kept
    monkeypatch.setenv("GPG_MUJOCO_CACHE_MAX_MB", str(1_000 / 2**20))
    scene._compile(arena(6))
    assert not list(tiny_cache.glob("disks_*"))


def test_zero_cap_keeps_nothing_and_bad_caps_are_named(tiny_cache, monkeypatch):
    monkeypatch.setenv("GPG_MUJOCO_CACHE_MAX_MB", "0")
    assert isinstance(scene._compile(arena(3)), mujoco.MjModel)
    assert not list(tiny_cache.iterdir())
    for bad in ("lots", "-1", "nan"):
        monkeypatch.setenv("GPG_MUJOCO_CACHE_MAX_MB", bad)
        with pytest.raises(ConfigError, match="GPG_MUJOCO_CACHE_MAX_MB"):
            scene.cache_max_bytes()
    monkeypatch.delenv("GPG_MUJOCO_CACHE_MAX_MB")
    assert scene.cache_max_bytes() == 1024 * 2**20
