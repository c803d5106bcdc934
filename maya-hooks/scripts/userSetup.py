"""Maya runs this at start-up (it is on the module's scripts path): adds the audio2rig menu and
shelf button once the UI exists. Nothing happens in batch mode (mayapy, farm renders)."""

import maya.cmds as cmds
import maya.utils


def _audio2rig_install() -> None:
    try:
        from audio2rig_hooks import maya_ui

        maya_ui.install()
    except Exception as e:  # a broken tool must not break Maya's start-up
        cmds.warning(f"audio2rig: the menu could not be installed: {e}")


if not cmds.about(batch=True):
    # Deferred: the main window and the shelves do not exist yet while userSetup runs.
    maya.utils.executeDeferred(_audio2rig_install)
