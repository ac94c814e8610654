"""A family's ``impairments:`` block: the scenario block's shape (harness.impairments),
where any number may also be a distribution (``{uniform: [lo, hi]}``, ``{choice:
[...]}``), item by item in a tuple (``wheel_radius_error: [{uniform: [-0.005, 0.005]},
0.0]``). A key left out is the base scenario's (or the ideal robot's).

The schema is made from the ``Impairments`` dataclasses themselves, so a key added
there can be drawn without a change here. The draws come from a stream of their own
(``SeedSequence(seed, spawn_key=(index, 1))``): a family draws the same layouts with
and without the block.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Any, get_args, get_origin

import numpy as np

from harness.campaign.dist import Dist, draw
from harness.config import ConfigError, from_dict, to_dict
from harness.impairments import Impairments

# keys that Impairments.check_period holds to a whole number of periods: a uniform's
# inner values would not be, so only a choice (of whole periods) can draw them
PERIOD_KEYS = ("timing.sonar_age_s",)


def _optional(tp):
    """X for ``X | None`` (the scenario schema's only unions), else tp."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        (inner,) = [a for a in get_args(tp) if a is not type(None)]
        return inner
    return tp


def _draw_type(tp):
    tp = _optional(tp)
    if dataclasses.is_dataclass(tp):
        return draw_schema(tp)
    if get_origin(tp) is tuple:
        return tuple[tuple(_draw_type(a) for a in get_args(tp))]
    return tp | Dist if tp in (int, float) else tp


@functools.lru_cache(maxsize=None)
def draw_schema(cls: type) -> type:
    """``cls`` with every number ``number | Dist`` and every key optional (None: not
    given); nested dataclasses likewise."""
    hints = typing.get_type_hints(cls)
    fields = [(f.name, _draw_type(hints[f.name]) | None, dataclasses.field(default=None))
              for f in dataclasses.fields(cls) if f.init]
    return dataclasses.make_dataclass(f"{cls.__name__}Draw", fields, frozen=True,
                                      namespace={"__module__": __name__})


ImpairmentsDraw = draw_schema(Impairments)


def _is_int(tp) -> bool:
    """Whether a draw-schema leaf (``int | Dist | None``) is an integer key."""
    return int in (get_args(tp) or (tp,))


def _values(obj, pick, key: str = "") -> dict:
    """The block as a plain mapping of the keys it gives, each distribution replaced
    by ``pick(dotted key, dist, integer)``, in field order (the draws' order)."""
    hints = typing.get_type_hints(type(obj))
    out = {}
    for f in dataclasses.fields(obj):
        v, k = getattr(obj, f.name), f"{key}.{f.name}" if key else f.name
        if v is None:
            continue
        if isinstance(v, Dist):
            out[f.name] = pick(k, v, _is_int(hints[f.name]))
        elif dataclasses.is_dataclass(v):
            out[f.name] = _values(v, pick, k)
        elif isinstance(v, tuple):
            items = get_args(_optional(hints[f.name]))
            out[f.name] = [pick(f"{k}[{i}]", x, _is_int(t)) if isinstance(x, Dist) else x
                           for i, (x, t) in enumerate(zip(v, items))]
        else:
            out[f.name] = v
    return out


def _merge(base: dict, given: dict) -> dict:
    out = dict(base)
    for k, v in given.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _build(block, base: Impairments | None, pick, path, Ts: float) -> Impairments:
    doc = _merge(to_dict(base) if base is not None else {}, _values(block, pick))
    imp = from_dict(Impairments, doc, path, "impairments")
    imp.check_period(Ts, path)
    return imp


def _endpoint(x: float, integer: bool):
    # Dist holds floats: a whole endpoint of an integer key is that integer, any
    # other stays a float so that from_dict names the key ("must be an integer")
    return int(x) if integer and x == int(x) else x


def _dists(block) -> list[tuple[str, Dist]]:
    found = []
    _values(block, lambda k, d, integer: found.append((k, d)))
    return found


def check_block(block, base: Impairments | None, Ts: float, path) -> None:
    """Every value each distribution can take builds a valid Impairments (each
    distribution at each of its endpoints or choices, the others at their first);
    errors name ``path`` and the dotted key."""
    for key, d in _dists(block):
        if key in PERIOD_KEYS and d.uniform is not None and d.uniform[0] != d.uniform[1]:
            raise ConfigError(path, f"impairments.{key}.uniform", "a whole number of periods: draw it from "
                              f"{{choice: [...]}} of multiples of Ts = {Ts} s")

    def first(k, d, integer):
        return _endpoint(d.values()[0], integer)

    _build(block, base, first, path, Ts)
    for key, d in _dists(block):
        for x in d.values():
            try:
                _build(block, base, lambda k, dd, i: _endpoint(x, i) if k == key else first(k, dd, i), path, Ts)
            except ConfigError as exc:
                raise ConfigError(path, exc.key, f"{exc.reason} (a value of the distribution {_show(d)})") \
                    from None


def _show(d: Dist) -> str:
    return f"uniform: {list(d.uniform)}" if d.uniform is not None else f"choice: {d.choice}"


def draw_block(block, base: Impairments | None, Ts: float, seed: int, index: int, path,
               source=None) -> Impairments:
    """Scenario ``index``'s impairments under campaign ``seed``: the base's (or the
    ideal robot's) with the block's keys replaced, each distribution drawn once
    (from ``source`` instead, where given: harness.falsify)."""
    rng = source or np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 1)))
    return _build(block, base, lambda k, d, integer: draw(rng, d, integer), path, Ts)


def set_key(imp: Impairments | None, key: str, value: Any, path, Ts: float) -> Impairments:
    """``imp`` (None: the ideal robot) with the dotted ``key`` (under ``impairments.``)
    set to ``value``, checked as a scenario's block is; errors name ``path`` and
    ``impairments.KEY``."""
    doc = to_dict(imp) if imp is not None else to_dict(Impairments())
    *parents, leaf = key.split(".")
    node, where = doc, "impairments"
    for p in parents:
        where += f".{p}"
        if node.get(p, {}) is None:          # an absent optional section (actuators.motor): its defaults
            node[p] = {}
        if not isinstance(node.get(p, {}), dict):
            raise ConfigError(path, where, "is a value, not a section")
        node = node.setdefault(p, {})
    node[leaf] = value
    imp = from_dict(Impairments, doc, path, "impairments")
    imp.check_period(Ts, path)
    return imp
