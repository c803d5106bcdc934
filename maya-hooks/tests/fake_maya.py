"""A recording stand-in for `maya.cmds` (and `maya.mel`): Maya cannot run here, so the adapter and
the UI are tested against this. It records every call with its arguments and simulates the small
part of a scene they touch: nodes and attributes, animation curves with keys and tangents (as
Maya evaluates unweighted fixed tangents: Hermite, angle = atan(slope * fps) in internal units),
sound nodes, animation layers, undo state and chunks, optionVars, and UI widgets (whose callbacks
tests can fire)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from audio2rig_hooks.curves import Key, evaluate


@dataclass
class FakeKey:
    value: float
    in_type: str = "auto"
    out_type: str = "auto"
    in_angle: float = 0.0
    out_angle: float = 0.0
    in_weight: float = 1.0
    out_weight: float = 1.0
    lock: bool = True
    # Weighted tangents as (x seconds, y) vectors, when set explicitly.
    in_xy: tuple[float, float] | None = None
    out_xy: tuple[float, float] | None = None


@dataclass
class FakeCurve:
    name: str
    kind: str  # animCurveTU / animCurveTL / animCurveTA
    keys: dict[float, FakeKey] = field(default_factory=dict)
    weighted: bool = False

    def times(self) -> list[float]:
        return sorted(self.keys)


class UndoError(AssertionError):
    pass


class FakeMaya:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.time_unit = "film"
        self.angle_unit = "deg"
        self.min_time = 1001.0
        self.max_time = 1010.0
        self.batch = False
        self.scene_name = ""
        # node -> {"type": ..., "attrs": {attr: value}, "aliases": {alias: real}}
        self.nodes: dict[str, dict[str, Any]] = {}
        self.sets_members: dict[str, list[str]] = {}
        self.curves: dict[str, FakeCurve] = {}  # plug (or "layer::plug") -> curve
        self.layers: dict[str, dict[str, Any]] = {}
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

    # --- recording ---

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        impl = getattr(type(self), "cmd_" + name, None)

        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls.append((name, args, kwargs))
            if self.fail_on == name:
                raise RuntimeError(f"{name}: simulated Maya error")
            if impl is not None:
                return impl(self, *args, **kwargs)
            return self._widget(name, args, kwargs)

        return call

    def called(self, name: str) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
        return [(a, k) for n, a, k in self.calls if n == name]

    # --- scene building (for tests, not recorded) ---

    def add_node(self, name: str, kind: str = "transform", **attrs: float) -> None:
        self.nodes[name] = {"type": kind, "attrs": dict(attrs), "aliases": {}}

    def add_blendshape(self, name: str, targets: list[str]) -> None:
        self.nodes[name] = {
            "type": "blendShape",
            "attrs": {"envelope": 1.0, **{f"weight[{i}]": 0.0 for i in range(len(targets))}},
            "aliases": {t: f"weight[{i}]" for i, t in enumerate(targets)},
        }

    def add_sound(self, name: str, path: str, offset: float, on_timeline: bool = True) -> None:
        self.nodes[name] = {
            "type": "audio",
            "attrs": {"filename": path, "offset": offset},
            "aliases": {},
        }
        if on_timeline:
            self.timeline_sound = name

    def key(self, plug: str, frame: float, value: float, **tangent: Any) -> None:
        curve = self._ensure_curve(plug)
        curve.keys[float(frame)] = FakeKey(value, **tangent)

    # --- helpers ---

    @property
    def fps(self) -> float:
        from audio2rig_hooks.maya_adapter import fps_for_unit

        return fps_for_unit(self.time_unit)

    def _split(self, plug: str) -> tuple[str, str]:
        node, _, attr = plug.partition(".")
        return node, attr

    def _real_attr(self, node: str, attr: str) -> str:
        return self.nodes[node]["aliases"].get(attr, attr)

    def _canonical(self, plug: str) -> str:
        """Plugs by alias: `bs.weight[0]` and `bs.mouth` are one plug, stored as the alias."""
        node, attr = self._split(plug)
        if node in self.nodes:
            for alias, real in self.nodes[node]["aliases"].items():
                if real == attr:
                    return f"{node}.{alias}"
        return plug

    def _kind_for(self, attr: str) -> str:
        if attr.startswith("rotate"):
            return "animCurveTA"
        if attr.startswith("translate"):
            return "animCurveTL"
        return "animCurveTU"

    def _ensure_curve(self, plug: str, layer: str | None = None) -> FakeCurve:
        plug = self._canonical(plug)
        key = plug if layer is None else f"{layer}::{plug}"
        if key not in self.curves:
            name = plug.replace(".", "_").replace(":", "_") + (f"_{layer}" if layer else "")
            self.curves[key] = FakeCurve(name, self._kind_for(self._split(plug)[1]))
        return self.curves[key]

    def _curve(self, target: str) -> FakeCurve | None:
        target = self._canonical(target)
        if target in self.curves:
            return self.curves[target]
        return next((c for c in self.curves.values() if c.name == target), None)

    def _scale(self, curve: FakeCurve) -> float:
        return math.pi / 180 if curve.kind == "animCurveTA" and self.angle_unit == "deg" else 1.0

    def hermite_keys(self, target: str) -> list[Key]:
        """The curve as Hermite keys in UI units (how this stand-in evaluates it)."""
        curve = self._curve(target)
        assert curve is not None, target
        s = self._scale(curve)
        return [
            Key(
                t,
                k.value,
                math.tan(math.radians(k.in_angle)) / self.fps / s,
                math.tan(math.radians(k.out_angle)) / self.fps / s,
            )
            for t, k in sorted(curve.keys.items())
        ]

    # --- scene commands ---

    def cmd_about(self, batch: bool = False, **_: Any) -> Any:
        return self.batch

    def cmd_currentUnit(self, query: bool = False, time: bool = False, angle: bool = False) -> str:
        assert query
        return self.time_unit if time else self.angle_unit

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
        node, attr = self._split(name)
        if node in self.nodes and attr:
            return attr in self.nodes[node]["attrs"] or attr in self.nodes[node]["aliases"]
        return False

    def cmd_nodeType(self, name: str) -> str:
        if name in self.sets_members:
            return "objectSet"
        if name in self.nodes:
            return self.nodes[name]["type"]
        curve = self._curve(name)
        if curve is not None:
            return curve.kind
        raise RuntimeError(f"No object matches name: {name}")

    def cmd_sets(self, name: str, query: bool = False) -> list[str]:
        return list(self.sets_members[name])

    def cmd_listAttr(
        self, node: str, keyable: bool = False, scalar: bool = False, multi: bool = False
    ) -> list[str]:
        return [a for a in self.nodes[node]["attrs"] if a not in ("filename", "offset")]

    def cmd_aliasAttr(self, node: str, query: bool = False) -> list[str]:
        out: list[str] = []
        for alias, real in self.nodes[node]["aliases"].items():
            out += [alias, real]
        return out

    def cmd_keyframe(
        self,
        target: str,
        query: bool = False,
        keyframeCount: bool = False,
        name: bool = False,
        timeChange: bool = False,
        valueChange: bool = False,
    ) -> Any:
        curve = self._curve(target)
        if keyframeCount:
            return len(curve.keys) if curve else 0
        if curve is None:
            return None
        if name:
            return [curve.name]
        if timeChange:
            return curve.times()
        if valueChange:
            return [curve.keys[t].value for t in curve.times()]
        raise AssertionError("unsupported keyframe query")

    def cmd_keyTangent(
        self,
        target: str,
        query: bool = False,
        edit: bool = False,
        time: tuple[float, float] | None = None,
        **flags: Any,
    ) -> Any:
        curve = self._curve(target)
        assert curve is not None, f"keyTangent on {target}: no curve"
        if query:
            (flag,) = flags
            if flag == "weightedTangents":
                return [curve.weighted]
            fields = {
                "inTangentType": "in_type",
                "outTangentType": "out_type",
                "inAngle": "in_angle",
                "outAngle": "out_angle",
                "inWeight": "in_weight",
                "outWeight": "out_weight",
                "lock": "lock",
            }
            if flag in fields:
                return [getattr(curve.keys[t], fields[flag]) for t in curve.times()]
            xy = {"ix": ("in_xy", 0), "iy": ("in_xy", 1), "ox": ("out_xy", 0), "oy": ("out_xy", 1)}[
                flag
            ]
            return [getattr(curve.keys[t], xy[0])[xy[1]] for t in curve.times()]
        assert edit
        if "weightedTangents" in flags:
            curve.weighted = flags.pop("weightedTangents")
        if not flags:
            return None
        assert time is not None, "keyTangent -edit without -time edits every key"
        k = curve.keys[float(time[0])]
        for flag, value in flags.items():
            if flag == "lock":
                k.lock = bool(value)
            elif flag == "inTangentType":
                k.in_type = value
            elif flag == "outTangentType":
                k.out_type = value
            elif flag == "inAngle":
                k.in_angle = value
                if k.lock:
                    k.out_angle = value
            elif flag == "outAngle":
                k.out_angle = value
                if k.lock:
                    k.in_angle = value
            elif flag == "inWeight":
                k.in_weight = value
            elif flag == "outWeight":
                k.out_weight = value
            else:
                raise AssertionError(f"unexpected keyTangent flag {flag}")
        return None

    def cmd_setKeyframe(
        self, plug: str, time: float, value: float, animLayer: str | None = None
    ) -> int:
        if animLayer is not None:
            assert plug in self.layers[animLayer]["attributes"], "plug not on the layer"
        curve = self._ensure_curve(plug, animLayer)
        curve.keys[float(time)] = FakeKey(value)
        return 1

    def cmd_cutKey(
        self, plug: str, time: tuple[float, float] | None = None, clear: bool = False
    ) -> int:
        key = self._canonical(plug)
        curve = self.curves.get(key)
        if curve is None:
            return 0
        doomed = [t for t in curve.keys if time is None or time[0] <= t <= time[1]]
        for t in doomed:
            del curve.keys[t]
        if not curve.keys:
            del self.curves[key]  # Maya deletes a curve left without keys
        return len(doomed)

    def cmd_getAttr(self, plug: str, time: float | None = None) -> Any:
        node, attr = self._split(plug)
        if attr in ("filename", "offset"):
            return self.nodes[node]["attrs"][attr]
        if self._curve(plug) is not None:
            return evaluate(self.hermite_keys(plug), self.min_time if time is None else time)
        return self.nodes[node]["attrs"][self._real_attr(node, attr)]

    def cmd_setAttr(self, plug: str, value: float) -> None:
        node, attr = self._split(plug)
        self.nodes[node]["attrs"][self._real_attr(node, attr)] = value

    def cmd_animLayer(
        self, name: str | None = None, edit: bool = False, query: bool = False, **flags: Any
    ) -> Any:
        if query:
            plug = flags["findCurveForPlug"]
            curve = self.curves.get(f"{name}::{self._canonical(plug)}")
            return [curve.name] if curve else []
        if edit:
            if "override" in flags:
                self.layers[name]["override"] = flags["override"]
            if "attribute" in flags:
                self.layers[name]["attributes"] += list(flags["attribute"])
            return None
        assert name not in self.layers
        self.layers[name] = {"override": False, "attributes": []}
        return name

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
