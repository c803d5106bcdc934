"""Maya's user interface for the hooks: the "audio2rig" menu and shelf button (installed by the
module's userSetup.py, deferred and skipped in batch mode), the publish and pull actions, and the
live preview window. Every Maya call goes through an injectable `cmds`, like the adapter's.

Per-user choices (show root, character, namespace, pull mode) persist in Maya optionVars.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable, Mapping, Sequence

from . import formats
from .drop import DropOptions, drop_sound
from .errors import HookError, MappingError
from .layout import Layout, find_results
from .maya_adapter import MayaScene
from .preview import CharacterStatus, DaemonClient, PreviewSession, preview_settings
from .publish import PublishOptions, publish
from .pull import (
    ADDITIVE,
    LAYER,
    OVERRIDE,
    REPLACE,
    PullOptions,
    latest_result_path,
    newer_version,
    pull,
    pull_records,
    reapply,
)

MENU = "audio2rigMenu"
SHELF = "audio2rig"
SHELF_LABEL = "audio2rig"
PUBLISH_WINDOW = "audio2rigPublishWindow"
PREVIEW_WINDOW = "audio2rigPreviewWindow"
TITLE = "audio2rig"
PULLS_WINDOW = "audio2rigPullsWindow"
# The character config's default emotions (audio2rig_core::character::DEFAULT_EMOTIONS), for
# when no answer of the model names its own (a daemon older than key files' `emotions`).
DEFAULT_EMOTIONS = ("neutral", "happy", "sad", "angry", "fearful", "surprised")
TANGENT_FILTERS = ("model", "clamped", "flat", "linear")
_VARS = {
    "root": "audio2rig_root",
    "character": "audio2rig_character",
    "manner": "audio2rig_manner",
    "namespace": "audio2rig_namespace",
    "selection_set": "audio2rig_selection_set",
    "patterns": "audio2rig_patterns",
    "mode": "audio2rig_pull_mode",
    "layer_kind": "audio2rig_layer_kind",
    "parts": "audio2rig_parts",
}


def _cmds(cmds: Any) -> Any:
    if cmds is None:
        from maya import cmds
    return cmds


def _mel(mel: Any) -> Any:
    if mel is None:
        from maya import mel
    return mel


def install(cmds: Any = None, mel: Any = None) -> bool:
    """Adds the menu and the shelf button; does nothing in batch mode (mayapy, render farm)."""
    cmds = _cmds(cmds)
    if cmds.about(batch=True):
        return False
    install_menu(cmds)
    install_shelf_button(cmds, _mel(mel))
    return True


def install_menu(cmds: Any) -> str:
    if cmds.menu(MENU, exists=True):
        cmds.deleteUI(MENU)
    menu = cmds.menu(MENU, label="audio2rig", parent="MayaWindow", tearOff=True)
    items: Sequence[tuple[str, str, Callable[[], object]]] = (
        ("Publish Shot Animation...", "Export the character's curves and audio", publish_window),
        (
            "Key the Shot's Sound",
            "Send the timeline's sound to the daemon, in the settings' character and manner",
            drop_shot_sound,
        ),
        ("Pull Latest Result", "Key the newest result of this shot onto the rig", pull_latest),
        ("Pull Key File...", "Key an .keys.json file onto the rig", pull_file),
        ("Live Preview...", "Emotion sliders that re-key the rig as you drag", preview_window),
        (
            "Pulled Results...",
            "What was pulled into this scene; re-apply newer versions",
            pulls_window,
        ),
    )
    for label, annotation, action in items:
        cmds.menuItem(
            label=label, annotation=annotation, parent=menu, command=_guarded(cmds, action)
        )
    cmds.menuItem(divider=True, parent=menu)
    cmds.menuItem(
        label="Settings...", parent=menu, command=_guarded(cmds, lambda: settings_window(cmds))
    )
    return menu


def install_shelf_button(cmds: Any, mel: Any) -> str:
    """One "audio2rig" shelf with one button that opens the live preview; re-created at each
    start so an update of the module updates the button."""
    top = mel.eval("$audio2rig_tmp = $gShelfTopLevel")
    if not cmds.shelfLayout(SHELF, exists=True):
        cmds.shelfLayout(SHELF, parent=top)
    for child in cmds.shelfLayout(SHELF, query=True, childArray=True) or []:
        if cmds.shelfButton(child, query=True, label=True) == SHELF_LABEL:
            cmds.deleteUI(child)
    return cmds.shelfButton(
        parent=SHELF,
        label=SHELF_LABEL,
        annotation="audio2rig: live preview of the shot's dialogue on the rig",
        image="pythonFamily.png",
        imageOverlayLabel="a2r",
        sourceType="python",
        command="import audio2rig_hooks.maya_ui as ui; ui.preview_window()",
    )


def _guarded(cmds: Any, action: Callable[[], object]) -> Callable[..., None]:
    """A UI callback that shows a hook error in a dialog instead of a stack trace."""

    def run(*_args: object) -> None:
        try:
            action()
        except HookError as e:
            show_error(cmds, e)

    return run


def show_error(cmds: Any, error: Exception) -> None:
    cmds.warning(f"audio2rig: {error}")
    cmds.confirmDialog(title=TITLE, message=str(error), button=["OK"], icon="warning")


# --- per-user settings ----------------------------------------------------------------------------


def get_var(cmds: Any, key: str, default: str = "") -> str:
    name = _VARS[key]
    if cmds.optionVar(exists=name):
        return str(cmds.optionVar(query=name))
    return default


def set_var(cmds: Any, key: str, value: str) -> None:
    cmds.optionVar(stringValue=(_VARS[key], value))


def layout_for(cmds: Any) -> Layout:
    root = get_var(cmds, "root") or os.environ.get("AUDIO2RIG_ROOT", "")
    if not root:
        raise HookError("no show root: set it in audio2rig > Settings (or AUDIO2RIG_ROOT)")
    return Layout.from_env(root)


def shot_of_scene(cmds: Any, layout: Layout) -> tuple[str, str]:
    scene = cmds.file(query=True, sceneName=True) or ""
    found = layout.shot_of(scene) if scene else None
    if not found:
        raise HookError(
            f"cannot tell the shot: the scene {scene or '(unsaved)'} is not saved below the show "
            f"root {layout.root} in a <seq>/<shot> folder"
        )
    return found


def settings_window(cmds: Any = None) -> None:
    """Show root, character, namespace and pull mode, kept in optionVars."""
    cmds = _cmds(cmds)
    name = "audio2rigSettingsWindow"
    if cmds.window(name, exists=True):
        cmds.deleteUI(name)
    cmds.window(name, title=f"{TITLE} settings")
    cmds.columnLayout(adjustableColumn=True, rowSpacing=4)
    fields = {}
    for key, label in (
        ("root", "Show root"),
        ("character", "Character"),
        ("manner", "Manner (empty: none)"),
        ("namespace", "Namespace"),
        ("selection_set", "Selection set"),
        ("patterns", "Name patterns"),
    ):
        fields[key] = cmds.textFieldGrp(label=label, text=get_var(cmds, key))
    mode = cmds.optionMenuGrp(label="Pull onto")
    for m in (REPLACE, LAYER):
        cmds.menuItem(label=m, parent=mode + "|OptionMenu")
    cmds.optionMenuGrp(mode, edit=True, value=get_var(cmds, "mode", REPLACE))
    kind = cmds.optionMenuGrp(label="Layer")
    for k in (OVERRIDE, ADDITIVE):
        cmds.menuItem(label=k, parent=kind + "|OptionMenu")
    cmds.optionMenuGrp(kind, edit=True, value=get_var(cmds, "layer_kind", OVERRIDE))
    parts = cmds.textFieldGrp(
        label="Face parts (empty: all)", text=get_var(cmds, "parts"), annotation="mouth, upper"
    )

    def save(*_args: object) -> None:
        for key, f in fields.items():
            set_var(cmds, key, cmds.textFieldGrp(f, query=True, text=True).strip())
        set_var(cmds, "mode", cmds.optionMenuGrp(mode, query=True, value=True))
        set_var(cmds, "layer_kind", cmds.optionMenuGrp(kind, query=True, value=True))
        set_var(cmds, "parts", cmds.textFieldGrp(parts, query=True, text=True).strip())
        cmds.deleteUI(name)

    cmds.button(label="Save", command=save)
    cmds.showWindow(name)


# --- publish -------------------------------------------------------------------------------------


def settings_character(cmds: Any) -> str:
    """The Settings' character, which publishing and dropping need."""
    character = get_var(cmds, "character")
    if not character:
        raise HookError("no character: set it in audio2rig > Settings")
    return character


def publish_options(cmds: Any, layout: Layout, emotion: Mapping[str, float]) -> PublishOptions:
    seq, shot = shot_of_scene(cmds, layout)
    character = settings_character(cmds)
    patterns = [p for p in get_var(cmds, "patterns").replace(",", " ").split() if p]
    namespace = get_var(cmds, "namespace") or None
    return PublishOptions(
        seq=seq,
        shot=shot,
        character=character,
        emotion=dict(emotion),
        manner=get_var(cmds, "manner") or None,
        selection_set=get_var(cmds, "selection_set") or None,
        patterns=patterns,
        namespace=namespace,
    )


def known_status(cmds: Any, client: DaemonClient | None = None) -> CharacterStatus:
    """What the daemon says of the settings' character: its manners (the default first) and
    manner doubts; nothing when it has none, or no daemon answers (publishing needs no
    daemon)."""
    character = get_var(cmds, "character")
    if not character:
        return CharacterStatus([], [])
    try:
        return (client or DaemonClient(timeout=2.0)).character_status(character)
    except HookError as e:
        print(f"{TITLE}: manners not listed: {e}")
        return CharacterStatus([], [])


def publish_window(cmds: Any = None, client: DaemonClient | None = None) -> None:
    """The emotion label and the shot's manner, then Publish: the shot's controllers, keys,
    samples and sound."""
    cmds = _cmds(cmds)
    if cmds.window(PUBLISH_WINDOW, exists=True):
        cmds.deleteUI(PUBLISH_WINDOW)
    cmds.window(PUBLISH_WINDOW, title=f"{TITLE}: publish")
    cmds.columnLayout(adjustableColumn=True, rowSpacing=4)
    cmds.text(label="Emotion of this shot (weights; all 0 = unlabelled)", align="left")
    sliders = {
        e: cmds.floatSliderGrp(label=e, field=True, minValue=0.0, maxValue=1.0, value=0.0)
        for e in model_emotions(cmds)
    }
    # How the shot was animated, for a cast by manner: a menu of the manners the daemon lists
    # (the default first), else a field. The choice becomes the settings' manner, which the
    # live preview keys in too.
    status = known_status(cmds, client)
    manners = status.manners
    current = get_var(cmds, "manner")
    if manners:
        manner = cmds.optionMenuGrp(label="Manner of this shot")
        for i, m in enumerate(manners):
            label = f"{m} (default)" if i == 0 else m
            cmds.menuItem(label=label, parent=manner + "|OptionMenu")
        chosen = manners.index(current) if current in manners else 0
        cmds.optionMenuGrp(manner, edit=True, select=chosen + 1)
    else:
        manner = cmds.textFieldGrp(label="Manner (empty: none)", text=current)
    # The daemon's last training found this shot's curves unlike its manner's other shots.
    try:
        seq, shot = shot_of_scene(cmds, layout_for(cmds))
    except HookError:
        seq = shot = ""
    for doubt in (d for d in status.manner_doubts if seq and d.of_shot(seq, shot)):
        cmds.text(label=f"Check: {doubt.summary()}", align="left", wordWrap=True)

    def chosen_manner() -> str:
        if manners:
            return manners[cmds.optionMenuGrp(manner, query=True, select=True) - 1]
        return cmds.textFieldGrp(manner, query=True, text=True).strip()

    def run() -> None:
        layout = layout_for(cmds)
        emotion = {e: cmds.floatSliderGrp(s, query=True, value=True) for e, s in sliders.items()}
        set_var(cmds, "manner", chosen_manner())
        opts = publish_options(cmds, layout, {e: w for e, w in emotion.items() if w > 0})
        result = publish(MayaScene(cmds), layout, opts)
        print(result.summary())
        cmds.confirmDialog(title=TITLE, message=result.summary(), button=["OK"])
        cmds.deleteUI(PUBLISH_WINDOW)

    cmds.button(label="Publish", command=_guarded(cmds, run))
    cmds.showWindow(PUBLISH_WINDOW)


def drop_shot_sound(cmds: Any = None) -> None:
    """Sends the timeline's sound to the shot's drop folder, keyed for the settings' character
    in the settings' manner from the sound's frame; Pull Latest Result brings the keys in."""
    cmds = _cmds(cmds)
    layout = layout_for(cmds)
    seq, shot = shot_of_scene(cmds, layout)
    opts = DropOptions(seq, shot, settings_character(cmds), manner=get_var(cmds, "manner") or None)
    result = drop_sound(MayaScene(cmds), layout, opts)
    print(result.summary())
    cmds.inViewMessage(assistMessage=result.summary(), position="topCenter", fade=True)


# --- pull ----------------------------------------------------------------------------------------


def model_emotions(cmds: Any, layout: Layout | None = None) -> list[str]:
    """The emotion names of the character's model, as its newest result in this shot names them
    (key files carry `emotions`); the default six when there is none to ask."""
    try:
        layout = layout or layout_for(cmds)
        seq, shot = shot_of_scene(cmds, layout)
    except HookError:
        return list(DEFAULT_EMOTIONS)
    character = get_var(cmds, "character")
    for r in find_results(layout, seq, shot):
        if not r.keys_path:
            continue
        try:
            kf = formats.read_keys(r.keys_path)
        except HookError:
            continue
        if kf.emotions and (not character or kf.character == character):
            return list(kf.emotions)
    return list(DEFAULT_EMOTIONS)


def _parts(cmds: Any) -> list[str] | None:
    text = get_var(cmds, "parts").replace(",", " ").split()
    return text or None


def pull_options(cmds: Any, scene: MayaScene) -> PullOptions:
    """Namespace, mode, layer and face parts from the settings; keys start at the sound's frame
    when there is one (a result's frames count from the start of its WAV)."""
    sound = scene.sound()
    return PullOptions(
        namespace=get_var(cmds, "namespace") or None,
        mode=get_var(cmds, "mode", REPLACE),
        layer_kind=get_var(cmds, "layer_kind", OVERRIDE),
        parts=_parts(cmds),
        align_to=sound.start_frame if sound is not None else None,
    )


def pull_keys(cmds: Any, keys: formats.KeyFile, source: str | None = None) -> None:
    """Pulls, first listing in one dialog every channel that cannot be set (missing, locked,
    driven, not keyable) and asking before setting the others; nothing changes before."""
    scene = MayaScene(cmds)
    opts = pull_options(cmds, scene)
    try:
        report = pull(scene, keys, opts, source)
    except MappingError as e:
        answer = cmds.confirmDialog(
            title=TITLE,
            message=f"{e}\n\nSet the channels that can be set?",
            button=["Set the others", "Cancel"],
            defaultButton="Cancel",
            cancelButton="Cancel",
            dismissString="Cancel",
        )
        if answer != "Set the others":
            return
        opts.allow_missing = True
        report = pull(scene, keys, opts, source)
    print(report.summary())
    cmds.inViewMessage(
        assistMessage=report.summary().splitlines()[0], position="topCenter", fade=True
    )
    if len(report.summary().splitlines()) > 1:
        cmds.confirmDialog(title=TITLE, message=report.summary(), button=["OK"])


def pull_latest(cmds: Any = None, client: DaemonClient | None = None) -> None:
    """The shot's newest result: from its results folder, or the daemon's API when this
    workstation does not see the folder."""
    cmds = _cmds(cmds)
    layout = layout_for(cmds)
    seq, shot = shot_of_scene(cmds, layout)
    path = latest_result_path(layout, seq, shot, client or DaemonClient())
    pull_keys(cmds, formats.read_keys(path), path)


def pull_file(cmds: Any = None) -> None:
    cmds = _cmds(cmds)
    picked = cmds.fileDialog2(fileFilter="audio2rig keys (*.keys.json)", fileMode=1)
    if picked:
        pull_keys(cmds, formats.read_keys(picked[0]), picked[0])


def pulls_window(cmds: Any = None) -> list[dict[str, Any]]:
    """What was pulled into this scene (recorded with it): which result and version, model,
    settings and when; a button re-applies a newer version of a result the same way."""
    cmds = _cmds(cmds)
    scene = MayaScene(cmds)
    records = pull_records(scene)
    if cmds.window(PULLS_WINDOW, exists=True):
        cmds.deleteUI(PULLS_WINDOW)
    cmds.window(PULLS_WINDOW, title=f"{TITLE}: pulled results")
    cmds.columnLayout(adjustableColumn=True, rowSpacing=4)
    if not records:
        cmds.text(label="Nothing has been pulled into this scene.", align="left")
    for record in reversed(records):
        version = record.get("result_version")
        model = record.get("model") or {}
        cmds.text(
            label=(
                f"{record.get('name') or 'preview'}"
                f"{f' v{version:03d}' if isinstance(version, int) else ''}: "
                f"model {model.get('id')} v{model.get('version')}, frames "
                f"{'..'.join(str(f) for f in record.get('frames') or [])}, {record.get('mode')}"
                f"{' on ' + record['layer'] if record.get('layer') else ''}, "
                f"{record.get('applied_at')}"
            ),
            align="left",
        )
        newer = newer_version(record)
        if newer is not None:

            def again(
                *_args: object, record: dict[str, Any] = record, path: str = newer[1]
            ) -> None:
                report = reapply(scene, record, path)
                print(report.summary())
                cmds.deleteUI(PULLS_WINDOW)

            cmds.button(label=f"Re-apply the newer v{newer[0]:03d}", command=_guarded(cmds, again))
    cmds.showWindow(PULLS_WINDOW)
    return records


# --- live preview --------------------------------------------------------------------------------


class PreviewController:
    """The preview window's state and what its controls do, apart from the widgets: a slider
    move re-asks the daemon (at most every `min_interval` s while dragging; always on release)."""

    def __init__(
        self,
        session: PreviewSession,
        emotions: Sequence[str] = DEFAULT_EMOTIONS,
        min_interval: float = 0.2,
        clock: Callable[[], float] = time.monotonic,
        manner: str | None = None,
    ) -> None:
        self.session = session
        # The manner a cast by manner keys in (the settings' field; None: the cast's default).
        self.manner = manner
        self.emotion = {e: 0.0 for e in emotions}
        self.key_density = 1.0
        self.tangent = "model"
        self.rate = 1
        self.threshold = 0.0
        self.min_interval = min_interval
        self.clock = clock
        self._last_request = -1e9

    def settings(self) -> dict[str, Any]:
        return preview_settings(
            emotion=self.emotion,
            key_density=self.key_density,
            tangent=self.tangent,
            rate=self.rate,
            value={"threshold": self.threshold} if self.threshold > 0 else None,
            manner=self.manner,
        )

    def set_emotion(self, name: str, weight: float, dragging: bool = False) -> bool:
        self.emotion[name] = float(weight)
        return self.refresh(dragging)

    def set_key_density(self, value: float, dragging: bool = False) -> bool:
        self.key_density = float(value)
        return self.refresh(dragging)

    def set_tangent(self, value: str) -> bool:
        self.tangent = value
        return self.refresh()

    def set_rate(self, value: int) -> bool:
        self.rate = int(value)
        return self.refresh()

    def set_threshold(self, value: float, dragging: bool = False) -> bool:
        self.threshold = float(value)
        return self.refresh(dragging)

    def refresh(self, dragging: bool = False) -> bool:
        """Asks the daemon and re-keys the rig; while dragging, skipped if the last request was
        too recent (the release always asks). Returns whether it asked."""
        now = self.clock()
        if dragging and now - self._last_request < self.min_interval:
            return False
        self._last_request = now
        self.session.update(self.settings())
        return True

    def set_part(self, part: str, on: bool, parts: Sequence[str]) -> bool:
        """Previews (and applies) only the chosen face parts."""
        chosen = list(self.session.options.parts or parts)
        chosen = [p for p in chosen if p != part] + ([part] if on else [])
        self.session.set_parts([p for p in parts if p in chosen])
        return self.refresh()

    def apply(self) -> None:
        self.session.apply()

    def cancel(self) -> None:
        self.session.cancel()


def preview_window(cmds: Any = None, client: DaemonClient | None = None) -> PreviewController:
    """The live preview: a slider per emotion, the filters and key density; Apply keeps the keys
    (one undo), Cancel (or closing the window) restores what was there."""
    cmds = _cmds(cmds)
    scene = MayaScene(cmds)
    sound = scene.sound()
    if sound is None:
        raise HookError("the scene has no sound on the timeline: add the shot's dialogue first")
    if cmds.window(PREVIEW_WINDOW, exists=True):
        cmds.deleteUI(PREVIEW_WINDOW)
    opts = pull_options(cmds, scene)
    opts.align_to = sound.start_frame

    def confirm(problems: list[str]) -> bool:
        answer = cmds.confirmDialog(
            title=TITLE,
            message="These channels cannot be set and are left out:\n  "
            + "\n  ".join(problems)
            + "\n\nPreview the others?",
            button=["Preview the others", "Cancel"],
            defaultButton="Preview the others",
            cancelButton="Cancel",
            dismissString="Cancel",
        )
        return answer == "Preview the others"

    session = PreviewSession(
        scene,
        client or DaemonClient(),
        sound.path,
        opts,
        get_var(cmds, "character") or None,
        confirm=confirm,
    )
    ctl = PreviewController(session, manner=get_var(cmds, "manner") or None)

    def guarded(f: Callable[..., object]) -> Callable[..., None]:
        def run(*args: object) -> None:
            try:
                f(*args)
            except HookError as e:
                cmds.warning(f"audio2rig preview: {e}")

        return run

    # The first answer names the model's emotions (and the result's face parts).
    guarded(ctl.refresh)()
    if session.closed:
        return ctl
    answer = session.last_keys
    if answer is not None and answer.emotions:
        ctl.emotion = {e: 0.0 for e in answer.emotions}
    parts = sorted({c.part for c in answer.channels}) if answer is not None else []

    window = cmds.window(
        PREVIEW_WINDOW, title=f"{TITLE}: live preview of {os.path.basename(sound.path)}"
    )
    cmds.columnLayout(adjustableColumn=True, rowSpacing=4)
    # What the daemon says of these keys (a manner left to the cast's default, say).
    for note in answer.notes if answer is not None else []:
        cmds.text(label=f"Note: {note}", align="left", wordWrap=True)
    cmds.text(label="Emotion", align="left", font="boldLabelFont")
    for e in ctl.emotion:
        cmds.floatSliderGrp(
            label=e,
            field=True,
            minValue=0.0,
            maxValue=1.0,
            value=0.0,
            dragCommand=guarded(lambda v, e=e: ctl.set_emotion(e, v, dragging=True)),
            changeCommand=guarded(lambda v, e=e: ctl.set_emotion(e, v)),
        )
    cmds.text(label="Keys and filters", align="left", font="boldLabelFont")
    cmds.floatSliderGrp(
        label="key density",
        field=True,
        minValue=0.25,
        maxValue=4.0,
        value=1.0,
        dragCommand=guarded(lambda v: ctl.set_key_density(v, dragging=True)),
        changeCommand=guarded(ctl.set_key_density),
    )
    tangent = cmds.optionMenuGrp(label="tangents", changeCommand=guarded(ctl.set_tangent))
    for t in TANGENT_FILTERS:
        cmds.menuItem(label=t, parent=tangent + "|OptionMenu")
    cmds.intSliderGrp(
        label="animate on",
        field=True,
        minValue=1,
        maxValue=4,
        value=1,
        changeCommand=guarded(ctl.set_rate),
    )
    cmds.floatSliderGrp(
        label="rest threshold",
        field=True,
        minValue=0.0,
        maxValue=0.2,
        value=0.0,
        dragCommand=guarded(lambda v: ctl.set_threshold(v, dragging=True)),
        changeCommand=guarded(ctl.set_threshold),
    )
    if len(parts) > 1:
        cmds.text(label="Face parts", align="left", font="boldLabelFont")
        for part in parts:
            cmds.checkBox(
                label=part,
                value=opts.parts is None or part in opts.parts,
                changeCommand=guarded(lambda on, part=part: ctl.set_part(part, bool(on), parts)),
            )
    cmds.rowLayout(numberOfColumns=2)

    def finish(keep: bool) -> None:
        if keep:
            ctl.apply()
        else:
            ctl.cancel()
        if cmds.window(PREVIEW_WINDOW, exists=True):
            cmds.deleteUI(PREVIEW_WINDOW)

    cmds.button(label="Apply", command=guarded(lambda *_: finish(True)))
    cmds.button(label="Cancel", command=guarded(lambda *_: finish(False)))
    # Closing the window any other way restores the rig too (cancel after apply does nothing).
    cmds.scriptJob(uiDeleted=[window, guarded(ctl.cancel)], runOnce=True)
    cmds.showWindow(window)
    return ctl
