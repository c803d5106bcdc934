"""audio2rig's DCC hooks: publish a shot's animation, pull results back as keys, preview emotions
live. A pure-Python core (formats, curves, names, errors, publish, pull, preview, drop) written
against the `dcc.Scene` interface, with adapters for Maya (`maya_adapter`, `maya_ui`) and Blender
(`blender_adapter`). Python 3.7+ standard library only (Maya 2022 and newer)."""

__version__ = "0.1.0"
