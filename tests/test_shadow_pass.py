"""The EGL renderer's shadow-map switch (drivers/pybullet/shadow.py): the flag is found
in the loaded plugin through its ELF symbol table, it changes the rendered image the
way the pass does (the floor, found by back-projecting the depth image, loses the
shadow pass's shading: independent of the shading itself), each renderer keeps its
own setting, and every case where the flag cannot be found is refused with a reason
rather than written blindly. No timing is asserted here (BENCHMARKS.md)."""

from __future__ import annotations

import ctypes
import importlib.util
import os
import shutil
import subprocess

import numpy as np
import pytest

import drivers
from drivers import DriverConfigurationError
from drivers.pybullet import shadow
from drivers.pybullet.camera import linear_depth


def _egl_driver(sc, **options):
    """A configured, active pybullet driver rendering with EGL (skipped where EGL does not load)."""
    d = drivers.create("pybullet", sc, sensors="rendered", **options)
    d.configure()
    if d.renderer.name != "egl":
        d.close()
        pytest.skip(f"the EGL renderer does not load here: {d.renderer.reason}")
    d.activate()
    return d


def _floor_gray(d) -> tuple[np.ndarray, np.ndarray]:
    """The gray level of every floor pixel of a frame at the driver's pose (pixels
    whose depth back-projects to within 5 mm of z = 0, closer than 20 m), and the frame."""
    _, C, R, _, _ = d._state()
    rgb, buf = d.renderer.render(d.intr, C, R, d.proj)
    z = linear_depth(buf)
    v, u = np.mgrid[0:d.intr.height, 0:d.intr.width]
    cam = np.stack([(v - d.intr.cy) * z / d.intr.fy, -(u - d.intr.cx) * z / d.intr.fx, z], axis=-1)
    world_z = C[2] + cam @ R[:, 2]
    floor = (np.abs(world_z) < 0.005) & (z < 20.0)
    assert floor.sum() > 50_000           # the lower half of the image is floor
    return rgb.astype(float).mean(axis=2)[floor], rgb


def _spread(g: np.ndarray) -> float:
    p5, p95 = np.percentile(g, [5, 95])
    return float(p95 - p5)


@pytest.mark.pybullet
@pytest.mark.slow
def test_the_pass_off_leaves_the_floor_one_shade_and_on_brings_its_artifacts_back(paper):
    """The shadow pass with the scene's grazing light shades the flat floor unevenly
    (73 gray levels between its 5th and 95th percentiles here); without it the floor
    is one shade up to its distance gradient (13 levels). Drivers made one after
    another in one process: each renders with its own setting."""
    frames = []
    for mode in ("on", "off", "on", "off"):
        d = _egl_driver(paper, shadow_pass=mode)
        try:
            assert d.info()["shadow_pass"] == mode
            frames.append((mode, *_floor_gray(d)))
        finally:
            d.close()
    spread = {m: [_spread(g) for mm, g, _ in frames if mm == m] for m in ("on", "off")}
    assert max(spread["off"]) < 25 and min(spread["on"]) > 50, spread
    assert np.array_equal(frames[0][2], frames[2][2]) and np.array_equal(frames[1][2], frames[3][2])
    assert not np.array_equal(frames[0][2], frames[1][2])


@pytest.mark.pybullet
def test_one_renderer_switched_both_ways_renders_what_each_setting_renders(paper):
    d = _egl_driver(paper, shadow_pass="on")
    try:
        first = _floor_gray(d)[1]
        assert d.renderer.set_shadow_pass("off") == "off"
        off = _floor_gray(d)[1]
        assert not np.array_equal(off, first)
        assert d.renderer.set_shadow_pass("on") == "on"
        assert np.array_equal(_floor_gray(d)[1], first)
        assert d.renderer.set_shadow_pass("off") == "off"
        assert np.array_equal(_floor_gray(d)[1], off)
    finally:
        d.close()


@pytest.mark.pybullet
def test_auto_switches_the_pass_off_where_it_can(paper):
    d = _egl_driver(paper)
    try:
        assert d.info()["shadow_pass"] == "off"
    finally:
        d.close()


@pytest.mark.pybullet
def test_bad_shadow_pass_values_are_refused(paper):
    d = drivers.create("pybullet", paper, sensors="rendered", shadow_pass="sometimes")
    with pytest.raises(DriverConfigurationError, match="shadow_pass must be auto, on or off"):
        d.configure()
    d.close()


@pytest.mark.pybullet
def test_tinyrenderer_has_no_shadow_pass_to_switch(paper):
    d = drivers.create("pybullet", paper, sensors="rendered", renderer="tiny", shadow_pass="off")
    try:
        d.configure()
        assert d.info()["shadow_pass"] == "none"
    finally:
        d.close()


# ---- where the flag cannot be found --------------------------------------------------

def _plugin() -> str:
    spec = importlib.util.find_spec("eglRenderer")
    if spec is None or spec.origin is None:
        pytest.skip("pybullet's eglRenderer module is not installed")
    return spec.origin


def _tool(name: str) -> str:
    """A binutils program; in CI (which installs binutils) its absence is a failure, not a skip."""
    path = shutil.which(name)
    if path is None:
        if os.environ.get("HARNESS_CI"):
            pytest.fail(f"binutils' {name} is missing in CI (.ci/system-packages installs it)")
        pytest.skip(f"binutils' {name} is not installed")
    return path


def test_a_file_that_is_not_elf_is_refused(tmp_path):
    f = tmp_path / "plugin.so"
    f.write_bytes(b"MZ\x90\x00" + bytes(200))
    with pytest.raises(shadow.ShadowPassUnavailable, match="not a 64-bit little-endian ELF"):
        shadow.locate(str(f))


def test_a_truncated_plugin_is_refused_not_crashed_on(tmp_path):
    f = tmp_path / "eglRenderer.so"
    f.write_bytes(open(_plugin(), "rb").read(4096))        # the header, the section table cut off
    with pytest.raises(shadow.ShadowPassUnavailable, match="cannot read"):
        shadow.locate(str(f))


def test_a_stripped_plugin_is_refused(tmp_path):
    strip = _tool("strip")
    f = tmp_path / "eglRenderer.so"
    shutil.copy(_plugin(), f)
    subprocess.run([strip, "--strip-all", str(f)], check=True)
    with pytest.raises(shadow.ShadowPassUnavailable, match="no single one-byte 'useShadowMap'"):
        shadow.locate(str(f))


def test_a_plugin_not_loaded_in_this_process_is_refused(tmp_path):
    """A copy of the plugin at another path has the symbol, but nothing maps it:
    RTLD_NOLOAD finds no such library, so no address is computed at all."""
    f = tmp_path / "eglRenderer_copy.so"
    shutil.copy(_plugin(), f)
    with pytest.raises(shadow.ShadowPassUnavailable, match="not loaded in this process"):
        shadow.locate(str(f))


@pytest.mark.pybullet
def test_the_flag_found_is_the_byte_the_symbol_table_names(paper):
    """Independent of the code's own arithmetic: binutils' readelf gives the symbol's
    value, /proc/self/maps the plugin's lowest mapping (the load address: the
    plugin's first segment starts at offset 0, address 0)."""
    readelf = _tool("readelf")
    d = _egl_driver(paper, shadow_pass="on")
    try:
        path = d.renderer.origin
        out = subprocess.run([readelf, "-Ws", path], check=True, capture_output=True, text=True).stdout
        value = [int(line.split()[1], 16) for line in out.splitlines() if line.split()[-1:] == ["useShadowMap"]]
        assert len(value) == 1
        with open("/proc/self/maps") as maps:
            base = min(int(line.split()[0].split("-")[0], 16) for line in maps
                       if line.rstrip().endswith(path) and int(line.split()[2], 16) == 0)
        assert ctypes.addressof(shadow.flag(path)) == base + value[0]
        # a load address one page off is refused before anything is written
        with pytest.raises(shadow.ShadowPassUnavailable, match="load address does not match"):
            shadow._checked(base + 4096, base + value[0], path)
    finally:
        d.close()


@pytest.mark.pybullet
@pytest.mark.slow
def test_a_shared_clients_renderer_takes_each_drivers_setting(paper):
    """Campaign workers keep one client, and its renderer, for every run: a run with
    the pass on, then one with the default, render as drivers of their own do."""
    from drivers.pybullet import PyBulletClient

    alone = {}
    for mode in ("on", "auto"):
        d = _egl_driver(paper, shadow_pass=mode)
        try:
            alone[mode] = _floor_gray(d)[1]
        finally:
            d.close()
    client = PyBulletClient()
    try:
        for mode in ("on", "auto", "on"):
            d = _egl_driver(paper, shadow_pass=mode, client=client)
            try:
                assert d.info()["shadow_pass"] == ("on" if mode == "on" else "off")
                assert np.array_equal(_floor_gray(d)[1], alone[mode])
            finally:
                d.close()
    finally:
        client.close()
