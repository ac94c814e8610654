"""The switch of PyBullet's EGL renderer's shadow-map pass.

The EGL plugin renders every camera image twice: first the scene from the light into
a 4096 × 4096 shadow map, then the image itself. PyBullet has no call that turns the
first pass off in this renderer (``getCameraImage(shadow=0)`` and
``configureDebugVisualizer(COV_ENABLE_SHADOWS, 0)`` reach TinyRenderer and the GUI,
not the plugin), and on Mesa's llvmpipe it is a large part of each frame's cost
(``harness bench`` measures it). The pass is decided by one global of the plugin's own code,
``useShadowMap`` (a ``bool`` in GLInstancingRenderer.cpp, true unless a GUI turns it
off), and this module finds that byte in the loaded plugin and sets it.

Finding it: the symbol's offset comes from the plugin file's ELF symbol table, the
library's load address from an exported function of it (PyBullet's entry point,
``dlsym`` through ctypes on the handle of the already loaded file: ``RTLD_NOLOAD``).
The byte is written only if that address is where the file's first page is mapped,
the byte lies in a writable mapping of that same file and it holds 0 or 1; anything
else (no symbol table, another format, not loaded) leaves the pass as it is and says why.
"""

from __future__ import annotations

import ctypes
import os
import struct
from pathlib import Path

SYMBOL = "useShadowMap"
MODES = ("auto", "on", "off")           # the backends' shadow_pass option
_SHT_SYMTAB, _SHT_DYNSYM = 2, 11
_STT_OBJECT, _STT_FUNC = 1, 2


class ShadowPassUnavailable(RuntimeError):
    """The shadow-map pass cannot be switched in this PyBullet build (the reason says why)."""


def _sections(data: bytes) -> list[tuple]:
    """(type, offset, size, link, entsize) of each section of a 64-bit little-endian ELF file."""
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ShadowPassUnavailable("the plugin is not a 64-bit little-endian ELF file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    out = []
    for k in range(shnum):
        _, typ, _, _, off, size, link, _, _, entsize = struct.unpack_from("<IIQQQQIIQQ", data, shoff + k * shentsize)
        out.append((typ, off, size, link, entsize))
    return out


def _symbols(data: bytes, sections: list[tuple], kind: int):
    """(name, type, section index, value, size) of each symbol in the tables of ``kind``."""
    for typ, off, size, link, entsize in sections:
        if typ != kind or entsize == 0:
            continue
        str_off = sections[link][1]
        for at in range(off, off + size, entsize):
            name_at, info, _, shndx, value, sym_size = struct.unpack_from("<IBBHQQ", data, at)
            end = data.index(b"\0", str_off + name_at)
            yield data[str_off + name_at:end].decode("ascii", "replace"), info & 0xF, shndx, value, sym_size


ENTRY = "initPlugin_eglRendererPlugin"       # the function PyBullet itself looks the plugin up by


def _offsets(path: str) -> tuple[int, str, int]:
    """The flag's offset in the library, and an exported function of the plugin
    with its offset (the pair that gives the load address): PyBullet's entry point
    where it exports one, else the first defined function."""
    try:
        data = Path(path).read_bytes()
        return _offsets_in(data, path)
    except (OSError, struct.error, IndexError, ValueError) as exc:      # unreadable or malformed
        raise ShadowPassUnavailable(f"cannot read {Path(path).name}'s symbol table ({exc})") from exc


def _offsets_in(data: bytes, path: str) -> tuple[int, str, int]:
    sections = _sections(data)
    flag = [v for n, t, ndx, v, sz in _symbols(data, sections, _SHT_SYMTAB)
            if n == SYMBOL and t == _STT_OBJECT and ndx != 0 and sz == 1]
    if len(flag) != 1:
        raise ShadowPassUnavailable(f"{Path(path).name} has no single one-byte '{SYMBOL}' in its symbol table "
                                    "(stripped, or another renderer version)")
    funcs = [(name, value) for name, typ, ndx, value, _ in _symbols(data, sections, _SHT_DYNSYM)
             if typ == _STT_FUNC and ndx != 0 and value and name]
    if not funcs:
        raise ShadowPassUnavailable(f"{Path(path).name} exports no function to locate it by")
    name, value = next((f for f in funcs if f[0] == ENTRY), funcs[0])
    return flag[0], name, value


def _mappings(path: str) -> list[tuple[int, int, str, int]]:
    """(start, end, permissions, file offset) of this process's mappings of the file ``path``."""
    real = os.path.realpath(path)
    out = []
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                parts = line.split(maxsplit=5)
                if len(parts) == 6 and os.path.realpath(parts[5].strip()) == real:
                    lo, hi = (int(x, 16) for x in parts[0].split("-"))
                    out.append((lo, hi, parts[1], int(parts[2], 16)))
    except OSError as exc:
        raise ShadowPassUnavailable(f"cannot read this process's mappings ({exc})") from exc
    return out


def _checked(base: int, addr: int, path: str) -> None:
    """The load address must be where the file's first page is mapped (a DSO's first
    segment: file offset 0 at address 0), and the flag in a writable mapping of it."""
    maps = _mappings(path)
    starts = [lo for lo, _, _, off in maps if off == 0]
    if base % 4096 or not starts or base != min(starts):
        raise ShadowPassUnavailable("the plugin's load address does not match its mapping in this process")
    if not any(lo <= addr < hi and "w" in perm for lo, hi, perm, _ in maps):
        raise ShadowPassUnavailable(f"'{SYMBOL}' does not fall in a writable mapping of the plugin")


def locate(path: str) -> ctypes.c_ubyte:
    """The shadow-map flag of the EGL plugin loaded from ``path`` (already loaded:
    PyBullet's ``loadPlugin`` did it). Raises ShadowPassUnavailable with the reason."""
    flag_offset, func, func_offset = _offsets(path)
    try:
        lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)
        base = ctypes.cast(lib[func], ctypes.c_void_p).value - func_offset
    except (OSError, AttributeError) as exc:
        raise ShadowPassUnavailable(f"the plugin is not loaded in this process ({exc})") from exc
    addr = base + flag_offset
    _checked(base, addr, path)
    byte = ctypes.c_ubyte.from_address(addr)
    if byte.value not in (0, 1):
        raise ShadowPassUnavailable(f"'{SYMBOL}' holds {byte.value}, not a bool")
    return byte


_FLAGS: dict[str, ctypes.c_ubyte | ShadowPassUnavailable] = {}


def flag(path: str) -> ctypes.c_ubyte:
    """``locate(path)``, once per process (its refusal too: the file is not read
    again). The address stays valid: ctypes never closes the handle ``locate``
    opened, so the library stays mapped (and keeps its globals) after PyBullet
    unloads the plugin, and a later ``loadPlugin`` maps nothing new."""
    if path not in _FLAGS:
        try:
            _FLAGS[path] = locate(path)
        except ShadowPassUnavailable as exc:
            _FLAGS[path] = exc
    found = _FLAGS[path]
    if isinstance(found, ShadowPassUnavailable):
        raise found
    return found


def located(path: str) -> ctypes.c_ubyte | None:
    """The flag if some renderer in this process has located it, else None."""
    found = _FLAGS.get(path)
    return None if isinstance(found, ShadowPassUnavailable) or found is None else found
