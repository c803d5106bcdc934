"""A stand-in for Maya (`maya.cmds`, `maya.mel`, `maya.api.OpenMaya`, `maya.api.OpenMayaAnim`):
Maya cannot run here, so the adapter and the UI are tested against this. It records every call
with its arguments (`calls`, cmds and API alike) and models the small part of a scene they touch
the way Maya documents it, on its own terms, without the project's conversion code:

- Units. Maya keeps values in internal units (centimetres, radians) and shows them in the UI
  units of `currentUnit` (`-linear`, `-angle`, `-time`). `keyframe -q -valueChange`, `getAttr`
  and `setAttr` speak UI units; MFnAnimCurve speaks internal units (`getTangentXY`: "seconds for
  time, centimeters for linear, radians for angles").
- Keys. An animation curve node (animCurveTL/TA/TU: time to distance, angle, plain number)
  holds keys at times in seconds with values in internal units, each with an in and an out
  tangent type and tangent vector `(x seconds, y internal units)` (the node's kix/kiy, kox/koy;
  `keyTangent -ix/-iy/-ox/-oy`). Unweighted curves keep only the vector's direction, stored as a
  unit vector (flat is `kix 1, kiy 0` as Maya ASCII files show); on weighted curves the Bezier
  control points are `key + vector / 3`.
- Angles. `keyTangent -inAngle/-outAngle` report and take the vector's angle in UI units: time
  in frames of the scene's time unit and the value in its UI unit, in the UI angle unit. So a
  tangent rising one UI unit per frame is 45 degrees at any frame rate, and
  `deg = atan(kiy_ui / (kix * fps))`.
- Tangent types. `fixed` keeps its vector; flat, step and stepnext are level; linear points at
  the neighbouring key; spline at the secant between the neighbours; clamped, auto and plateau
  like spline but level at an extremum or next to an equal value. Maya recomputes the computed
  types whenever a neighbour changes (Maya's exact formulas are not documented; these are the
  stand-in's). `keyTangent -lock` makes the in and out direction one; setting an angle or a
  vector makes that side `fixed`.
- Evaluation: Hermite on unweighted curves, Bezier on weighted ones, step holds; pre/post
  infinity constant or linear. Animation layers blend on top of the base: override
  `base * (1 - w) + layer * w`, additive `base + w * layer`, the weight an attribute of the
  layer (keyable).
- Nodes: attributes that may be locked, not keyable, or driven by a connection (a constraint,
  a driven key's animCurveU*); keying a locked or driven attribute fails as in Maya; a curve
  left without keys is deleted; `fileInfo` scene metadata; optionVars, undo state and chunks,
  and UI widgets whose callbacks tests can fire.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

# --- Maya's units (currentUnit's names) ----------------------------------------------------------

TIME_FPS = {
    "game": 15.0,
    "film": 24.0,
    "pal": 25.0,
    "ntsc": 30.0,
    "show": 48.0,
    "palf": 50.0,
    "ntscf": 60.0,
}
CM_PER = {
    "mm": 0.1,
    "millimeter": 0.1,
    "cm": 1.0,
    "centimeter": 1.0,
    "m": 100.0,
    "meter": 100.0,
    "km": 100000.0,
    "kilometer": 100000.0,
    "in": 2.54,
    "inch": 2.54,
    "ft": 30.48,
    "foot": 30.48,
    "yd": 91.44,
    "yard": 91.44,
    "mi": 160934.4,
    "mile": 160934.4,
}
RAD_PER = {
    "deg": math.pi / 180.0,
    "degree": math.pi / 180.0,
    "rad": 1.0,
    "radian": 1.0,
    "min": math.pi / 10800.0,
    "sec": math.pi / 648000.0,
}
# MFnAnimCurve's enums (OpenMayaAnim).
API_TANGENTS = {
    0: "global",
    1: "fixed",
    2: "linear",
    3: "flat",
    4: "spline",
    5: "step",
    6: "slow",
    7: "fast",
    8: "clamped",
    9: "plateau",
    10: "stepnext",
    11: "auto",
}
API_INFINITY = {0: "constant", 1: "linear", 3: "cycle", 4: "cycleRelative", 5: "oscillate"}
CURVE_TYPES = {"animCurveTA": 0, "animCurveTL": 1, "animCurveTT": 2, "animCurveTU": 3}
COMPUTED = {"linear", "flat", "spline", "smooth", "step", "stepnext", "clamped", "auto", "plateau"}
# Times closer than this (seconds) are one key.
TIME_EPS = 1e-9


@dataclass
class FakeKey:
    t: float  # seconds
    v: float  # internal units
    in_type: str = "auto"
    out_type: str = "auto"
    ix: float = 1.0  # seconds
    iy: float = 0.0  # internal units
    ox: float = 1.0
    oy: float = 0.0
    lock: bool = True
    weight_lock: bool = True
    breakdown: bool = False


@dataclass
class FakeCurve:
    name: str
    kind: str  # animCurveTU / animCurveTL / animCurveTA
    keys: list[FakeKey] = field(default_factory=list)
    weighted: bool = False
    pre: str = "constant"
    post: str = "constant"

    def find(self, t: float) -> int | None:
        for i, k in enumerate(self.keys):
            if abs(k.t - t) <= TIME_EPS:
                return i
        return None


def _node(kind: str, kinds: dict[str, str] | None = None) -> dict[str, Any]:
    """A node: its type, attribute values (internal units), aliases, attribute kinds, locked and
    non-keyable attributes, default values, whether it comes from a referenced file."""
    return {
        "type": kind,
        "attrs": {},
        "aliases": {},
        "kinds": dict(kinds or {}),
        "locked": set(),
        "nonkeyable": set(),
        "defaults": {},
        "referenced": False,
    }


class UndoError(AssertionError):
    pass


class MayaError(RuntimeError):
    """What maya.cmds raises."""


class FakeMaya:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.time_unit = "film"
        self.linear_unit = "cm"
        self.angle_unit = "deg"
        self.min_time = 1001.0
        self.max_time = 1010.0
        self.batch = False
        self.scene_name = ""
        # node -> {"type", "attrs": {attr: internal value}, "aliases", "kinds", "locked",
        # "nonkeyable", "defaults", "referenced"}
        self.nodes: dict[str, dict[str, Any]] = {}
        self.sets_members: dict[str, list[str]] = {}
        self.curves: dict[str, FakeCurve] = {}  # curve node name -> curve
        # destination plug -> source plug (`curve.output`, `constraint.ctx`, ...)
        self.connections: dict[str, str] = {}
        # layer -> {"override": bool, "attributes": [plugs], "curves": {plug: curve name}}
        self.layers: dict[str, dict[str, Any]] = {}
        self.file_info: dict[str, str] = {}
        self.undo_state = True
        self.open_chunks = 0
        self.chunk_names: list[str] = []
        self.option_vars: dict[str, str] = {}
        self.timeline_sound: str | None = None
        self.ui: dict[str, dict[str, Any]] = {}
        self.dialog_answers: list[str] = []
        self.warnings: list[str] = []
        self.fail_on: str | None = None  # name of a command that raises (error paths)
        self._ui_counter = 0
        self.om = FakeOpenMaya(self)
        self.oma = FakeOpenMayaAnim(self)

    # --- recording ---

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        impl = getattr(type(self), "cmd_" + name, None)

        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls.append((name, args, kwargs))
            if self.fail_on == name:
                raise MayaError(f"{name}: simulated Maya error")
            if impl is not None:
                return impl(self, *args, **kwargs)
            return self._widget(name, args, kwargs)

        return call

    def record(self, name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        self.calls.append((name, args, kwargs))
        if self.fail_on == name:
            raise MayaError(f"{name}: simulated Maya error")

    def called(self, name: str) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
        return [(a, k) for n, a, k in self.calls if n == name]

    # --- units ---

    @property
    def fps(self) -> float:
        unit = self.time_unit
        if unit in TIME_FPS:
            return TIME_FPS[unit]
        return float(unit.rstrip("fpsd"))

    def per_ui(self, kind: str) -> float:
        """Internal units per UI unit of a curve or attribute kind."""
        if kind in ("animCurveTL", "linear"):
            return CM_PER[self.linear_unit]
        if kind in ("animCurveTA", "angular"):
            return RAD_PER[self.angle_unit]
        return 1.0

    def _ui_angle(self, radians: float) -> float:
        return radians / RAD_PER[self.angle_unit]

    def _from_ui_angle(self, value: float) -> float:
        return value * RAD_PER[self.angle_unit]

    def frame(self, t: float) -> float:
        return round(t * self.fps, 9)

    def seconds(self, frame: float) -> float:
        return frame / self.fps

    # --- scene building (for tests, not recorded) ---

    def add_node(
        self,
        name: str,
        kind: str = "transform",
        kinds: dict[str, str] | None = None,
        **attrs: float,
    ) -> None:
        """A node with attributes set in UI units; `translate*` attributes are distances and
        `rotate*` angles (Maya's own types for them), `kinds` overrides."""
        node = _node(kind, kinds)
        self.nodes[name] = node
        for attr, value in attrs.items():
            node["defaults"][attr] = 0.0
            node["attrs"][attr] = value * self.per_ui(self._attr_kind(name, attr))

    def add_blendshape(self, name: str, targets: list[str]) -> None:
        self.add_node(name, "blendShape", envelope=1.0)
        self.nodes[name]["defaults"]["envelope"] = 1.0
        for i, t in enumerate(targets):
            self.nodes[name]["attrs"][f"weight[{i}]"] = 0.0
            self.nodes[name]["defaults"][f"weight[{i}]"] = 0.0
            self.nodes[name]["aliases"][t] = f"weight[{i}]"

    def add_sound(self, name: str, path: str, offset: float, on_timeline: bool = True) -> None:
        self.nodes[name] = _node("audio")
        self.nodes[name]["attrs"] = {"filename": path, "offset": offset}
        if on_timeline:
            self.timeline_sound = name

    def lock(self, plug: str) -> None:
        node, attr = self._split(self._canonical(plug))
        self.nodes[node]["locked"].add(self._real_attr(node, attr))

    def make_nonkeyable(self, plug: str) -> None:
        node, attr = self._split(self._canonical(plug))
        self.nodes[node]["nonkeyable"].add(self._real_attr(node, attr))

    def drive(self, plug: str, source: str, source_type: str) -> None:
        """Connects `source` (`node.attr`, a node of `source_type`) into `plug`."""
        node = source.split(".", 1)[0]
        if node not in self.nodes:
            self.nodes[node] = _node(source_type)
        self.connections[self._canonical(plug)] = source

    def key(
        self,
        plug: str,
        frame: float,
        value: float,
        in_type: str | None = None,
        out_type: str | None = None,
        in_angle: float | None = None,
        out_angle: float | None = None,
        in_xy: tuple[float, float] | None = None,
        out_xy: tuple[float, float] | None = None,
        lock: bool | None = None,
        breakdown: bool = False,
        weighted: bool | None = None,
    ) -> FakeCurve:
        """A key as an animator would set it: the value in UI units; a side given an angle
        (degrees, in UI units: frames and UI value) or a raw internal vector is `fixed`, the
        others `auto` unless typed."""
        curve = self._ensure_curve(self._canonical(plug))
        if weighted is not None:
            curve.weighted = weighted
        i = self._insert(curve, self.seconds(frame), value * self.per_ui(curve.kind))
        k = curve.keys[i]
        given_in = in_angle is not None or in_xy is not None
        given_out = out_angle is not None or out_xy is not None
        k.in_type = in_type or ("fixed" if given_in else "auto")
        k.out_type = out_type or ("fixed" if given_out else "auto")
        k.breakdown = breakdown
        # Locked unless the two sides are set apart.
        apart = in_xy is not None or out_xy is not None or in_angle != out_angle
        k.lock = (not apart) if lock is None else lock
        for side, angle, xy in (("in", in_angle, in_xy), ("out", out_angle, out_xy)):
            if xy is not None:
                self._set_xy(curve, k, side, xy[0], xy[1], follow=False)
            elif angle is not None:
                self._set_angle(curve, k, side, math.radians(angle), follow=False)
        self._retangent(curve)
        return curve

    # --- helpers ---

    def _split(self, plug: str) -> tuple[str, str]:
        node, _, attr = plug.partition(".")
        return node, attr

    def _real_attr(self, node: str, attr: str) -> str:
        return self.nodes[node]["aliases"].get(attr, attr)

    def _canonical(self, plug: str) -> str:
        """Plugs by alias: `bs.weight[0]` and `bs.mouth` are one plug, kept as the alias."""
        node, attr = self._split(plug)
        if node in self.nodes:
            for alias, real in self.nodes[node]["aliases"].items():
                if real == attr:
                    return f"{node}.{alias}"
        return plug

    def _attr_kind(self, node: str, attr: str) -> str:
        kinds = self.nodes[node]["kinds"] if node in self.nodes else {}
        if attr in kinds:
            return kinds[attr]
        if attr.startswith("rotate"):
            return "angular"
        if attr.startswith("translate"):
            return "linear"
        return "unitless"

    def _curve_type_for(self, plug: str) -> str:
        node, attr = self._split(plug)
        return {"angular": "animCurveTA", "linear": "animCurveTL"}.get(
            self._attr_kind(node, attr), "animCurveTU"
        )

    def _unique_name(self, base: str) -> str:
        name, n = base, 1
        while name in self.curves or name in self.nodes:
            name, n = f"{base}{n}", n + 1
        return name

    def _base_curve_name(self, plug: str) -> str | None:
        src = self.connections.get(self._canonical(plug))
        if src is None:
            return None
        node = src.split(".", 1)[0]
        return node if node in self.curves else None

    def _ensure_curve(self, plug: str, layer: str | None = None) -> FakeCurve:
        plug = self._canonical(plug)
        if layer is not None:
            name = self.layers[layer]["curves"].get(plug)
            if name is None:
                node, attr = self._split(plug)
                name = self._unique_name(f"{node}_{attr}_{layer}".replace(":", "_"))
                self.curves[name] = FakeCurve(name, self._curve_type_for(plug))
                self.layers[layer]["curves"][plug] = name
            return self.curves[name]
        name = self._base_curve_name(plug)
        if name is None:
            node, attr = self._split(plug)
            name = self._unique_name(f"{node}_{attr}".replace(":", "_"))
            self.curves[name] = FakeCurve(name, self._curve_type_for(plug))
            self.connections[plug] = f"{name}.output"
        return self.curves[name]

    def _curve(self, target: str) -> FakeCurve | None:
        """A curve by node name, or the base curve driving a plug."""
        if target in self.curves:
            return self.curves[target]
        name = self._base_curve_name(target)
        return self.curves[name] if name else None

    def _insert(self, curve: FakeCurve, t: float, v: float) -> int:
        i = curve.find(t)
        if i is not None:
            curve.keys[i].v = v
            return i
        k = FakeKey(t, v)
        curve.keys.append(k)
        curve.keys.sort(key=lambda k: k.t)
        return curve.keys.index(k)

    def _delete_curve(self, name: str) -> None:
        self.curves.pop(name, None)
        for dst in [d for d, s in self.connections.items() if s.split(".", 1)[0] == name]:
            del self.connections[dst]
        for layer in self.layers.values():
            for plug in [p for p, c in layer["curves"].items() if c == name]:
                del layer["curves"][plug]

    # --- tangents ---

    def _set_xy(
        self, curve: FakeCurve, k: FakeKey, side: str, x: float, y: float, follow: bool = True
    ) -> None:
        if not curve.weighted:
            n = math.hypot(x, y) or 1.0
            x, y = x / n, y / n
        setattr(k, side[0] + "x", x)
        setattr(k, side[0] + "y", y)
        other = "o" if side == "in" else "i"
        if follow and k.lock:
            if curve.weighted and not k.weight_lock:
                # Same direction, the other side's own length.
                length = math.hypot(getattr(k, other + "x"), getattr(k, other + "y"))
                n = math.hypot(x, y) or 1.0
                x, y = x / n * length, y / n * length
            setattr(k, other + "x", x)
            setattr(k, other + "y", y)

    def _angle_of(self, curve: FakeCurve, k: FakeKey, side: str) -> float:
        """The side's angle in radians, in UI units (frames, UI value)."""
        x, y = getattr(k, side[0] + "x"), getattr(k, side[0] + "y")
        return math.atan2(y / self.per_ui(curve.kind), x * self.fps)

    def _weight_of(self, curve: FakeCurve, k: FakeKey, side: str) -> float:
        """The stand-in's weight: the vector's length in UI units (frames, UI value); 1 on
        unweighted curves, as Maya's .anim export writes them. (Maya documents no formula.)"""
        if not curve.weighted:
            return 1.0
        x, y = getattr(k, side[0] + "x"), getattr(k, side[0] + "y")
        return math.hypot(x * self.fps, y / self.per_ui(curve.kind))

    def _set_angle(
        self, curve: FakeCurve, k: FakeKey, side: str, radians: float, follow: bool = True
    ) -> None:
        length = self._weight_of(curve, k, side) if curve.weighted else 1.0
        x_frames, y_ui = length * math.cos(radians), length * math.sin(radians)
        self._set_xy(
            curve, k, side, x_frames / self.fps, y_ui * self.per_ui(curve.kind), follow=follow
        )

    def _set_weight(self, curve: FakeCurve, k: FakeKey, side: str, weight: float) -> None:
        if not curve.weighted:
            return
        a = self._angle_of(curve, k, side)
        x_frames, y_ui = weight * math.cos(a), weight * math.sin(a)
        setattr(k, side[0] + "x", x_frames / self.fps)
        setattr(k, side[0] + "y", y_ui * self.per_ui(curve.kind))

    def _retangent(self, curve: FakeCurve) -> None:
        """Recomputes the vectors of computed tangent types from the neighbours (per second)."""
        ks = curve.keys
        n = len(ks)

        def secant(a: int, b: int) -> float:
            return (ks[b].v - ks[a].v) / (ks[b].t - ks[a].t)

        for i, k in enumerate(ks):
            prev = i - 1 if i > 0 else None
            nxt = i + 1 if i + 1 < n else None
            for side in ("in", "out"):
                kind = k.in_type if side == "in" else k.out_type
                if kind == "global":
                    kind = "auto"
                if kind not in COMPUTED:
                    continue
                if kind in ("flat", "step", "stepnext"):
                    slope = 0.0
                elif kind == "linear":
                    a, b = (prev, i) if side == "in" else (i, nxt)
                    if a is None or b is None:
                        a, b = (i, nxt) if a is None else (prev, i)
                    slope = secant(a, b) if a is not None and b is not None else 0.0
                else:
                    if prev is not None and nxt is not None:
                        s0, s1 = secant(prev, i), secant(i, nxt)
                        clamp = kind in ("clamped", "auto", "plateau")
                        slope = 0.0 if clamp and s0 * s1 <= 0.0 else secant(prev, nxt)
                    elif kind in ("spline", "smooth") and n > 1:
                        slope = secant(i, nxt) if prev is None else secant(prev, i)
                    else:
                        slope = 0.0
                if curve.weighted:
                    j = prev if side == "in" else nxt
                    h = abs(ks[j].t - k.t) if j is not None else 1.0 / self.fps
                    x, y = h, slope * h
                else:
                    x, y = 1.0, slope
                self._set_xy(curve, k, side, x, y, follow=False)

    # --- evaluation ---

    def _eval(self, curve: FakeCurve, t: float) -> float:
        ks = curve.keys
        if not ks:
            return 0.0
        if t <= ks[0].t:
            if curve.pre == "linear" and ks[0].ix:
                return ks[0].v + (t - ks[0].t) * ks[0].iy / ks[0].ix
            return ks[0].v
        if t >= ks[-1].t:
            if curve.post == "linear" and ks[-1].ox:
                return ks[-1].v + (t - ks[-1].t) * ks[-1].oy / ks[-1].ox
            return ks[-1].v
        i = max(j for j, k in enumerate(ks) if k.t <= t)
        a, b = ks[i], ks[i + 1]
        if a.out_type == "step":
            return a.v
        if a.out_type == "stepnext":
            return b.v
        h = b.t - a.t
        if curve.weighted:
            p = [(a.t, a.v), (a.t + a.ox / 3, a.v + a.oy / 3), (b.t - b.ix / 3, b.v - b.iy / 3)]
            p.append((b.t, b.v))

            def at(c: int, u: float) -> float:
                w = 1 - u
                return (
                    w * w * w * p[0][c]
                    + 3 * w * w * u * p[1][c]
                    + 3 * w * u * u * p[2][c]
                    + u * u * u * p[3][c]
                )

            lo, hi = 0.0, 1.0
            for _ in range(80):
                mid = (lo + hi) / 2
                if at(0, mid) < t:
                    lo = mid
                else:
                    hi = mid
            return at(1, (lo + hi) / 2)
        m0 = a.oy / a.ox if a.ox else 0.0
        m1 = b.iy / b.ix if b.ix else 0.0
        s = (t - a.t) / h
        return (
            (2 * s**3 - 3 * s**2 + 1) * a.v
            + (s**3 - 2 * s**2 + s) * h * m0
            + (-2 * s**3 + 3 * s**2) * b.v
            + (s**3 - s**2) * h * m1
        )

    def _value(self, plug: str, t: float) -> float:
        """A plug's value in internal units at `t` seconds: the base, then each layer on it."""
        plug = self._canonical(plug)
        node, attr = self._split(plug)
        base = self._curve(plug)
        v = self._eval(base, t) if base else self.nodes[node]["attrs"][self._real_attr(node, attr)]
        for name, layer in self.layers.items():
            cname = layer["curves"].get(plug)
            if cname is None:
                continue
            wplug = f"{name}.weight"
            w = self._eval(self._curve(wplug), t) if self._curve(wplug) else layer["weight"]
            lv = self._eval(self.curves[cname], t)
            v = v * (1 - w) + lv * w if layer["override"] else v + w * lv
        return v

    def value_at(self, plug: str, frame: float) -> float:
        """What Maya shows for a plug at a frame (UI units)."""
        node, attr = self._split(self._canonical(plug))
        return self._value(plug, self.seconds(frame)) / self.per_ui(self._attr_kind(node, attr))

    def frames(self, plug: str, layer: str | None = None) -> list[float]:
        """The key frames of the plug's base curve (or its curve on `layer`)."""
        plug = self._canonical(plug)
        name = self.layers[layer]["curves"].get(plug) if layer else self._base_curve_name(plug)
        return [self.frame(k.t) for k in self.curves[name].keys] if name else []

    def curve_state(self, curve: str) -> dict[str, Any]:
        """Everything of a curve node (for exact before/after comparisons)."""
        c = self.curves[curve]
        return copy.deepcopy(vars(c))

    # --- scene commands ---

    def cmd_about(self, batch: bool = False, **_: Any) -> Any:
        return self.batch

    def cmd_currentUnit(
        self, query: bool = False, time: bool = False, angle: bool = False, linear: bool = False
    ) -> str:
        assert query
        if time:
            return self.time_unit
        return self.angle_unit if angle else self.linear_unit

    def cmd_playbackOptions(
        self, query: bool = False, minTime: bool = False, maxTime: bool = False
    ) -> float:
        assert query
        return self.min_time if minTime else self.max_time

    def cmd_timeControl(self, control: str, query: bool = False, sound: bool = False) -> Any:
        return self.timeline_sound or ""

    def cmd_workspace(self, expandName: str = "") -> str:
        return "/project/" + expandName

    def cmd_ls(
        self,
        *names: Any,
        type: Any = None,
        objectsOnly: bool = False,
        recursive: bool = False,
        **_: Any,
    ) -> list[str]:
        flat: list[str] = []
        for n in names:
            flat += list(n) if isinstance(n, (list, tuple)) else [n]
        types = [type] if isinstance(type, str) else list(type or [])
        if not flat:
            return [n for n, d in self.nodes.items() if not types or d["type"] in types]
        out = []
        for want in flat:
            for n in self.nodes:
                bare = n.rsplit(":", 1)[-1]
                if n == want or (recursive and bare == want):
                    out.append(n)
        return out

    def cmd_objExists(self, name: str) -> bool:
        if name in self.nodes or name in self.layers or name in self.sets_members:
            return True
        if name in self.curves:
            return True
        node, attr = self._split(name)
        if node in self.nodes and attr:
            return attr in self.nodes[node]["attrs"] or attr in self.nodes[node]["aliases"]
        return False

    def cmd_nodeType(self, name: str) -> str:
        if name in self.sets_members:
            return "objectSet"
        if name in self.nodes:
            return self.nodes[name]["type"]
        if name in self.curves:
            return self.curves[name].kind
        raise MayaError(f"No object matches name: {name}")

    def cmd_sets(self, name: str, query: bool = False) -> list[str]:
        return list(self.sets_members[name])

    def cmd_listAttr(
        self, node: str, keyable: bool = False, scalar: bool = False, multi: bool = False
    ) -> list[str]:
        d = self.nodes[node]
        return [
            a
            for a in d["attrs"]
            if a not in ("filename", "offset") and not (keyable and a in d["nonkeyable"])
        ]

    def cmd_aliasAttr(self, node: str, query: bool = False) -> list[str]:
        out: list[str] = []
        for alias, real in self.nodes[node]["aliases"].items():
            out += [alias, real]
        return out

    def cmd_attributeQuery(self, attr: str, node: str = "", listDefault: bool = False) -> Any:
        assert listDefault
        return [self.nodes[node]["defaults"].get(self._real_attr(node, attr), 0.0)]

    def cmd_referenceQuery(self, node: str, isNodeReferenced: bool = False) -> bool:
        return bool(self.nodes.get(node, {}).get("referenced"))

    def cmd_listConnections(
        self,
        plug: str,
        source: bool = True,
        destination: bool = True,
        plugs: bool = False,
        skipConversionNodes: bool = False,
    ) -> list[str] | None:
        src = self.connections.get(self._canonical(plug)) if source else None
        if src is None:
            return None
        return [src if plugs else src.split(".", 1)[0]]

    def cmd_connectAttr(self, source: str, destination: str, force: bool = False) -> None:
        dst = self._canonical(destination)
        if dst in self.connections and not force:
            raise MayaError(f"{destination} is already connected")
        self.connections[dst] = source

    def cmd_delete(self, *names: str) -> None:
        for name in names:
            if name in self.curves:
                self._delete_curve(name)
            elif name in self.nodes:
                del self.nodes[name]
            else:
                raise MayaError(f"No object matches name: {name}")

    def cmd_duplicate(self, name: str) -> list[str]:
        c = self.curves[name]
        new = self._unique_name(name)
        self.curves[new] = FakeCurve(new, c.kind, copy.deepcopy(c.keys), c.weighted, c.pre, c.post)
        return [new]

    def _targets(self, target: Any) -> list[FakeCurve]:
        names = target if isinstance(target, (list, tuple)) else [target]
        out = []
        for n in names:
            c = self._curve(n)
            if c is not None:
                out.append(c)
        return out

    @staticmethod
    def _ranges(time: Any) -> list[tuple[float, float]] | None:
        if time is None:
            return None
        if isinstance(time, tuple) and len(time) == 2 and not isinstance(time[0], tuple):
            return [(float(time[0]), float(time[1]))]
        if isinstance(time, (int, float)):
            return [(float(time), float(time))]
        return [(float(a), float(b)) for a, b in time]

    def _selected(self, curve: FakeCurve, time: Any) -> list[FakeKey]:
        ranges = self._ranges(time)
        if ranges is None:
            return list(curve.keys)
        eps = 1e-9  # frames are rounded to 1e-9 (seconds * fps)
        return [
            k for k in curve.keys if any(a - eps <= self.frame(k.t) <= b + eps for a, b in ranges)
        ]

    def cmd_keyframe(
        self,
        target: str,
        query: bool = False,
        keyframeCount: bool = False,
        name: bool = False,
        timeChange: bool = False,
        valueChange: bool = False,
        breakdown: bool = False,
        time: Any = None,
    ) -> Any:
        assert query
        curves = self._targets(target)
        if keyframeCount:
            return sum(len(self._selected(c, time)) for c in curves)
        if not curves:
            return None
        c = curves[0]
        if name:
            return [c.name]
        ks = self._selected(c, time)
        if timeChange:
            return [self.frame(k.t) for k in ks]
        if valueChange:
            return [k.v / self.per_ui(c.kind) for k in ks]
        if breakdown:
            return [self.frame(k.t) for k in ks if k.breakdown]
        raise AssertionError("unsupported keyframe query")

    def cmd_keyTangent(
        self,
        target: str,
        query: bool = False,
        edit: bool = False,
        time: Any = None,
        **flags: Any,
    ) -> Any:
        curves = self._targets(target)
        assert curves, f"keyTangent on {target}: no curve"
        curve = curves[0]
        if query:
            (flag,) = flags
            if flag == "weightedTangents":
                return [curve.weighted]
            ks = self._selected(curve, time)
            getters = {
                "inTangentType": lambda k: k.in_type,
                "outTangentType": lambda k: k.out_type,
                "inAngle": lambda k: self._ui_angle(self._angle_of(curve, k, "in")),
                "outAngle": lambda k: self._ui_angle(self._angle_of(curve, k, "out")),
                "inWeight": lambda k: self._weight_of(curve, k, "in"),
                "outWeight": lambda k: self._weight_of(curve, k, "out"),
                "lock": lambda k: k.lock,
                "weightLock": lambda k: k.weight_lock,
                "ix": lambda k: k.ix,
                "iy": lambda k: k.iy,
                "ox": lambda k: k.ox,
                "oy": lambda k: k.oy,
            }
            return [getters[flag](k) for k in ks]
        assert edit
        if "weightedTangents" in flags:
            weighted = bool(flags.pop("weightedTangents"))
            if weighted and not curve.weighted:
                curve.weighted = True
                self._weight_to_thirds(curve)
            curve.weighted = weighted
        if not flags:
            self._retangent(curve)
            return None
        assert time is not None, "keyTangent -edit without -time edits every key"
        for k in self._selected(curve, time):
            if "lock" in flags:
                k.lock = bool(flags["lock"])
            if "weightLock" in flags:
                k.weight_lock = bool(flags["weightLock"])
            for side in ("in", "out"):
                typ = flags.get(f"{side}TangentType")
                if typ is not None:
                    setattr(k, f"{side}_type", typ)
                x = flags.get(f"{side[0]}x")
                y = flags.get(f"{side[0]}y")
                if x is not None or y is not None:
                    cx, cy = getattr(k, side[0] + "x"), getattr(k, side[0] + "y")
                    self._set_xy(curve, k, side, cx if x is None else x, cy if y is None else y)
                    self._make_fixed(k, side, flags)
                if f"{side}Angle" in flags:
                    self._set_angle(curve, k, side, self._from_ui_angle(flags[f"{side}Angle"]))
                    self._make_fixed(k, side, flags)
                if f"{side}Weight" in flags:
                    self._set_weight(curve, k, side, flags[f"{side}Weight"])
            unknown = set(flags) - {
                "lock",
                "weightLock",
                "inTangentType",
                "outTangentType",
                "ix",
                "iy",
                "ox",
                "oy",
                "inAngle",
                "outAngle",
                "inWeight",
                "outWeight",
            }
            assert not unknown, f"unexpected keyTangent flags {unknown}"
        self._retangent(curve)
        return None

    @staticmethod
    def _make_fixed(k: FakeKey, side: str, flags: dict[str, Any]) -> None:
        """Setting a direction makes that side fixed (and the locked other side, which follows),
        unless the same call names their types."""
        other = "out" if side == "in" else "in"
        for s in (side, other) if k.lock else (side,):
            if f"{s}TangentType" not in flags:
                setattr(k, f"{s}_type", "fixed")

    def _weight_to_thirds(self, curve: FakeCurve) -> None:
        """Unweighted -> weighted: handles at one third of the neighbouring segments (the curve
        keeps its shape)."""
        ks = curve.keys
        for i, k in enumerate(ks):
            for side, j in (("in", i - 1), ("out", i + 1)):
                h = abs(ks[j].t - k.t) if 0 <= j < len(ks) else 1.0 / self.fps
                x, y = getattr(k, side[0] + "x"), getattr(k, side[0] + "y")
                slope = y / x if x else 0.0
                setattr(k, side[0] + "x", h)
                setattr(k, side[0] + "y", slope * h)

    def _check_keyable(self, plug: str) -> None:
        node, attr = self._split(plug)
        real = self._real_attr(node, attr)
        if real in self.nodes[node]["locked"]:
            raise MayaError(f"setKeyframe: the attribute '{plug}' is locked")
        src = self.connections.get(plug)
        if src is not None and src.split(".", 1)[0] not in self.curves:
            raise MayaError(f"setKeyframe: '{plug}' is driven by {src}")

    def cmd_setKeyframe(
        self,
        plug: str,
        time: float,
        value: float,
        animLayer: str | None = None,
        inTangentType: str | None = None,
        outTangentType: str | None = None,
    ) -> int:
        plug = self._canonical(plug)
        if plug.split(".", 1)[0] in self.layers:
            curve = self._ensure_curve(plug)
        else:
            self._check_keyable(plug)
            if animLayer is not None:
                assert plug in self.layers[animLayer]["attributes"], "plug not on the layer"
            curve = self._ensure_curve(plug, animLayer)
        i = self._insert(curve, self.seconds(float(time)), value * self.per_ui(curve.kind))
        k = curve.keys[i]
        if inTangentType:
            k.in_type = inTangentType
        if outTangentType:
            k.out_type = outTangentType
        self._retangent(curve)
        return 1

    def cmd_cutKey(self, target: str, time: Any = None, clear: bool = False) -> int:
        curves = self._targets(target)
        if not curves:
            return 0
        curve = curves[0]
        doomed = self._selected(curve, time)
        curve.keys = [k for k in curve.keys if k not in doomed]
        if not curve.keys:
            self._delete_curve(curve.name)  # Maya deletes a curve left without keys
        else:
            self._retangent(curve)
        return len(doomed)

    def cmd_setInfinity(
        self,
        target: str,
        query: bool = False,
        preInfinite: Any = None,
        postInfinite: Any = None,
    ) -> Any:
        (curve,) = self._targets(target)
        if query:
            return [curve.pre] if preInfinite else [curve.post]
        if preInfinite:
            curve.pre = preInfinite
        if postInfinite:
            curve.post = postInfinite
        return None

    def cmd_getAttr(
        self,
        plug: str,
        time: float | None = None,
        lock: bool = False,
        keyable: bool = False,
    ) -> Any:
        plug = self._canonical(plug)
        node, attr = self._split(plug)
        if attr in ("filename", "offset"):
            return self.nodes[node]["attrs"][attr]
        if node in self.layers and attr == "weight":
            c = self._curve(plug)
            t = self.seconds(self.min_time if time is None else time)
            return self._eval(c, t) if c else self.layers[node]["weight"]
        real = self._real_attr(node, attr)
        if lock:
            return real in self.nodes[node]["locked"]
        if keyable:
            return real not in self.nodes[node]["nonkeyable"]
        return self.value_at(plug, self.min_time if time is None else time)

    def cmd_setAttr(self, plug: str, value: float) -> None:
        plug = self._canonical(plug)
        node, attr = self._split(plug)
        if node in self.layers and attr == "weight":
            self.layers[node]["weight"] = value
            return
        real = self._real_attr(node, attr)
        if real in self.nodes[node]["locked"]:
            raise MayaError(f"setAttr: the attribute '{plug}' is locked")
        self.nodes[node]["attrs"][real] = value * self.per_ui(self._attr_kind(node, attr))

    def cmd_animLayer(
        self, name: str | None = None, edit: bool = False, query: bool = False, **flags: Any
    ) -> Any:
        if query:
            plug = self._canonical(flags["findCurveForPlug"])
            curve = self.layers[name]["curves"].get(plug)
            return [curve] if curve else []
        if edit:
            if "override" in flags:
                self.layers[name]["override"] = bool(flags["override"])
            if "attribute" in flags:
                self.layers[name]["attributes"] += [self._canonical(p) for p in flags["attribute"]]
            return None
        assert name not in self.layers
        # A new layer is additive at weight 1 (Maya's default).
        self.layers[name] = {"override": False, "attributes": [], "curves": {}, "weight": 1.0}
        return name

    def cmd_fileInfo(self, *args: str, query: bool = False, remove: str | None = None) -> Any:
        if remove is not None:
            self.file_info.pop(remove, None)
            return None
        if query:
            if args:
                return [self.file_info[args[0]]] if args[0] in self.file_info else []
            out: list[str] = []
            for k, v in self.file_info.items():
                out += [k, v]
            return out
        key, value = args
        self.file_info[key] = value
        return None

    def cmd_undoInfo(
        self,
        openChunk: bool = False,
        closeChunk: bool = False,
        chunkName: str = "",
        query: bool = False,
        state: bool = False,
        stateWithoutFlush: bool | None = None,
    ) -> Any:
        if openChunk:
            self.open_chunks += 1
            self.chunk_names.append(chunkName)
        elif closeChunk:
            if self.open_chunks == 0:
                raise UndoError("closeChunk without an open chunk")
            self.open_chunks -= 1
        elif query:
            return self.undo_state
        elif stateWithoutFlush is not None:
            self.undo_state = stateWithoutFlush
        return None

    def cmd_refresh(self, force: bool = False) -> None:
        return None

    def cmd_optionVar(
        self,
        exists: str | None = None,
        query: str | None = None,
        stringValue: tuple[str, str] | None = None,
    ) -> Any:
        if exists is not None:
            return exists in self.option_vars
        if query is not None:
            return self.option_vars[query]
        assert stringValue is not None
        self.option_vars[stringValue[0]] = stringValue[1]
        return None

    def cmd_file(self, query: bool = False, sceneName: bool = False) -> str:
        return self.scene_name

    def cmd_warning(self, message: str) -> None:
        self.warnings.append(message)

    def cmd_confirmDialog(self, **kwargs: Any) -> str:
        if self.dialog_answers:
            return self.dialog_answers.pop(0)
        return kwargs.get("button", ["OK"])[0]

    # --- UI widgets: recorded, named, their callbacks kept for tests to fire ---

    def cmd_optionMenuGrp(self, *args: Any, **kwargs: Any) -> Any:
        """As Maya documents optionMenu(Grp): the items are the menuItems parented to its
        `|OptionMenu`; `select` is the chosen item's index, the first being 1 (and chosen until
        another is), `value` the chosen item's label. Editing either to an item that is not
        there is an error."""
        name = args[0] if args and isinstance(args[0], str) else None
        if name is None or not (kwargs.get("query") or kwargs.get("edit")):
            return self._widget("optionMenuGrp", args, kwargs)
        items = [
            w["label"] for w in self.widgets("menuItem") if w.get("parent") == f"{name}|OptionMenu"
        ]
        widget = self.ui[name]
        chosen = widget.get("select") or (1 if items else 0)
        if kwargs.get("query"):
            if kwargs.get("select"):
                return chosen
            if kwargs.get("value"):
                return items[chosen - 1] if chosen else ""
            return self._widget("optionMenuGrp", args, kwargs)
        if "value" in kwargs:
            if kwargs["value"] not in items:
                raise MayaError(f"optionMenuGrp {name}: no item {kwargs['value']!r}")
            kwargs["select"] = items.index(kwargs.pop("value")) + 1
        if "select" in kwargs and not 1 <= kwargs["select"] <= len(items):
            raise MayaError(f"optionMenuGrp {name}: no item {kwargs['select']}")
        return self._widget("optionMenuGrp", args, kwargs)

    def _widget(self, kind: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        name = args[0] if args and isinstance(args[0], str) else None
        if kwargs.get("exists"):
            return name in self.ui
        if kwargs.get("query"):
            widget = self.ui[name]
            (flag,) = [k for k in kwargs if k != "query"]
            return widget.get(flag)
        if kwargs.get("edit"):
            self.ui[name].update({k: v for k, v in kwargs.items() if k != "edit"})
            return None
        if kind == "deleteUI":
            for n in args:
                self.ui.pop(n, None)
            return None
        if kind in ("showWindow", "setParent"):
            return None
        if name is None:
            self._ui_counter += 1
            name = f"{kind}{self._ui_counter}"
        self.ui[name] = {"kind": kind, **kwargs}
        return name

    def widgets(self, kind: str) -> list[dict[str, Any]]:
        return [w for w in self.ui.values() if w["kind"] == kind]


# --- maya.api.OpenMaya and OpenMayaAnim ---------------------------------------------------------


class _Recorder:
    """Records a method call on the scene's call list, as `om.<Class>.<method>`. The classes are
    bound to one stand-in scene by subclassing (`_maya`), so that they are classes, with their
    constants, as in Maya's modules."""

    _maya: FakeMaya
    _cls = ""

    def _rec(self, method: str, *args: Any, **kwargs: Any) -> None:
        self._maya.record(f"om.{self._cls}.{method}", args, kwargs)


class MTime:
    kSeconds = 1

    def __init__(self, value: float = 0.0, unit: int = 1) -> None:
        assert unit == MTime.kSeconds, "the stand-in models MTime in seconds only"
        self.seconds = float(value)

    def asUnits(self, unit: int) -> float:
        assert unit == MTime.kSeconds
        return self.seconds


class MPlug:
    def __init__(self, name: str) -> None:
        self._name = name

    def name(self) -> str:
        return self._name


class MObject:
    def __init__(self, node: str) -> None:
        self.node = node


class MSelectionList(_Recorder):
    _cls = "MSelectionList"

    def __init__(self) -> None:
        self._rec("__init__")
        self._items: list[str] = []

    def add(self, name: str) -> MSelectionList:
        self._rec("add", name)
        m = self._maya
        if not (m.cmd_objExists(name) or name in m.curves):
            raise RuntimeError(f"(kInvalidParameter): Object does not exist: {name}")
        self._items.append(name)
        return self

    def getPlug(self, i: int) -> MPlug:
        self._rec("getPlug", i)
        return MPlug(self._maya._canonical(self._items[i]))

    def getDependNode(self, i: int) -> MObject:
        self._rec("getDependNode", i)
        return MObject(self._items[i])


class FakeOpenMaya:
    """`maya.api.OpenMaya`, as far as the adapter uses it."""

    MTime = MTime
    MTimeArray = list
    MDoubleArray = list
    MIntArray = list

    def __init__(self, maya: FakeMaya) -> None:
        self.MSelectionList = type("MSelectionList", (MSelectionList,), {"_maya": maya})


class MFnAnimCurve(_Recorder):
    """`OpenMayaAnim.MFnAnimCurve`: times as MTime (seconds), values and tangent vectors in
    internal units (the documented getTangentXY units), tangent types as the API's enums."""

    kAnimCurveTA, kAnimCurveTL, kAnimCurveTT, kAnimCurveTU = 0, 1, 2, 3
    kTangentGlobal, kTangentFixed, kTangentLinear, kTangentFlat = 0, 1, 2, 3
    kTangentSmooth, kTangentStep, kTangentSlow, kTangentFast = 4, 5, 6, 7
    kTangentClamped, kTangentPlateau, kTangentStepNext, kTangentAuto = 8, 9, 10, 11
    kConstant, kLinear, kCycle, kCycleRelative, kOscillate = 0, 1, 3, 4, 5

    _cls = "MFnAnimCurve"

    def __init__(self, obj: Any = None) -> None:
        maya = self._maya
        self._rec("__init__", obj)
        self._curve: str | None = None
        if isinstance(obj, MPlug):
            name = maya._base_curve_name(obj.name())
            if name is None:
                raise RuntimeError(f"(kInvalidParameter): no animCurve drives {obj.name()}")
            self._curve = name
        elif isinstance(obj, MObject):
            if obj.node not in maya.curves:
                raise RuntimeError(f"(kInvalidParameter): {obj.node} is not an animCurve")
            self._curve = obj.node

    @property
    def _c(self) -> FakeCurve:
        assert self._curve is not None, "function set not attached"
        return self._maya.curves[self._curve]

    def create(self, plug: MPlug, animCurveType: int | None = None) -> MObject:
        self._rec("create", plug, animCurveType)
        m = self._maya
        target = m._canonical(plug.name())
        m._check_keyable(target)
        kinds = {v: k for k, v in CURVE_TYPES.items()}
        kind = kinds[animCurveType] if animCurveType is not None else m._curve_type_for(target)
        node, attr = m._split(target)
        name = m._unique_name(f"{node}_{attr}".replace(":", "_"))
        m.curves[name] = FakeCurve(name, kind)
        m.connections[target] = f"{name}.output"
        self._curve = name
        return MObject(name)

    def timedAnimCurveTypeForPlug(self, plug: MPlug) -> int:
        self._rec("timedAnimCurveTypeForPlug", plug)
        return CURVE_TYPES[self._maya._curve_type_for(plug.name())]

    def name(self) -> str:
        self._rec("name")
        return self._c.name

    @property
    def numKeys(self) -> int:
        self._rec("numKeys")
        return len(self._c.keys)

    @property
    def isWeighted(self) -> bool:
        self._rec("isWeighted")
        return self._c.weighted

    def input(self, i: int) -> MTime:
        self._rec("input", i)
        return MTime(self._c.keys[i].t)

    def value(self, i: int) -> float:
        self._rec("value", i)
        return self._c.keys[i].v

    def inTangentType(self, i: int) -> int:
        self._rec("inTangentType", i)
        return _api_type(self._c.keys[i].in_type)

    def outTangentType(self, i: int) -> int:
        self._rec("outTangentType", i)
        return _api_type(self._c.keys[i].out_type)

    def getTangentXY(self, i: int, isInTangent: bool) -> tuple[float, float]:
        self._rec("getTangentXY", i, isInTangent)
        k = self._c.keys[i]
        return (k.ix, k.iy) if isInTangent else (k.ox, k.oy)

    def tangentsLocked(self, i: int) -> bool:
        self._rec("tangentsLocked", i)
        return self._c.keys[i].lock

    def weightsLocked(self, i: int) -> bool:
        self._rec("weightsLocked", i)
        return self._c.keys[i].weight_lock

    def isBreakdown(self, i: int) -> bool:
        self._rec("isBreakdown", i)
        return self._c.keys[i].breakdown

    def setIsBreakdown(self, i: int, breakdown: bool) -> None:
        self._rec("setIsBreakdown", i, breakdown)
        self._c.keys[i].breakdown = bool(breakdown)

    def evaluate(self, at: MTime) -> float:
        self._rec("evaluate", at)
        return self._maya._eval(self._c, at.seconds)

    def addKeysWithTangents(
        self,
        times: Sequence[MTime],
        values: Sequence[float],
        tangentInType: int = 0,
        tangentOutType: int = 0,
        tangentInTypeArray: Sequence[int] | None = None,
        tangentOutTypeArray: Sequence[int] | None = None,
        tangentInXArray: Sequence[float] | None = None,
        tangentInYArray: Sequence[float] | None = None,
        tangentOutXArray: Sequence[float] | None = None,
        tangentOutYArray: Sequence[float] | None = None,
        tangentsLockedArray: Sequence[int] | None = None,
        weightsLockedArray: Sequence[int] | None = None,
        convertUnits: bool = True,
        keepExistingKeys: bool = False,
        change: Any = None,
    ) -> MFnAnimCurve:
        """Keys with their tangents in one call. With keepExistingKeys False the curve's keys are
        cleared first. Only the internal-unit form (convertUnits=False) is modelled."""
        self._rec("addKeysWithTangents", len(times), keepExistingKeys=keepExistingKeys)
        assert not convertUnits, "the stand-in models tangents in internal units only"
        m, c = self._maya, self._c
        n = len(times)
        arrays = (
            tangentInTypeArray,
            tangentOutTypeArray,
            tangentInXArray,
            tangentInYArray,
            tangentOutXArray,
            tangentOutYArray,
            tangentsLockedArray,
            weightsLockedArray,
        )
        assert len(values) == n and all(a is None or len(a) == n for a in arrays)
        if not keepExistingKeys:
            c.keys = []
        for i in range(n):
            k = c.keys[m._insert(c, times[i].seconds, float(values[i]))]
            k.in_type = API_TANGENTS[
                tangentInTypeArray[i] if tangentInTypeArray is not None else tangentInType
            ]
            k.out_type = API_TANGENTS[
                tangentOutTypeArray[i] if tangentOutTypeArray is not None else tangentOutType
            ]
            if tangentsLockedArray is not None:
                k.lock = bool(tangentsLockedArray[i])
            if weightsLockedArray is not None:
                k.weight_lock = bool(weightsLockedArray[i])
            if tangentInXArray is not None and tangentInYArray is not None:
                m._set_xy(c, k, "in", tangentInXArray[i], tangentInYArray[i], follow=False)
            if tangentOutXArray is not None and tangentOutYArray is not None:
                m._set_xy(c, k, "out", tangentOutXArray[i], tangentOutYArray[i], follow=False)
        m._retangent(c)
        return self


def _api_type(name: str) -> int:
    if name == "smooth":
        name = "spline"
    return next(i for i, n in API_TANGENTS.items() if n == name)


class FakeOpenMayaAnim:
    """`maya.api.OpenMayaAnim`, as far as the adapter uses it."""

    def __init__(self, maya: FakeMaya) -> None:
        self.MFnAnimCurve = type("MFnAnimCurve", (MFnAnimCurve,), {"_maya": maya})


class FakeMel:
    def __init__(self) -> None:
        self.evals: list[str] = []

    def eval(self, code: str) -> str:
        self.evals.append(code)
        if "$gPlayBackSlider" in code:
            return "timeControl1"
        if "$gShelfTopLevel" in code:
            return "ShelfLayout"
        raise AssertionError(f"unexpected mel: {code}")


def install_api(monkeypatch: Any, maya: FakeMaya) -> None:
    """Makes `maya.api.OpenMaya` and `maya.api.OpenMayaAnim` importable as the stand-in's (the
    adapter imports them when it first needs them)."""
    import sys
    import types

    pkg = sys.modules.get("maya") or types.ModuleType("maya")
    api = types.ModuleType("maya.api")
    api.OpenMaya = maya.om  # type: ignore[attr-defined]
    api.OpenMayaAnim = maya.oma  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "maya", pkg)
    monkeypatch.setitem(sys.modules, "maya.api", api)
    monkeypatch.setitem(sys.modules, "maya.api.OpenMaya", maya.om)
    monkeypatch.setitem(sys.modules, "maya.api.OpenMayaAnim", maya.oma)
