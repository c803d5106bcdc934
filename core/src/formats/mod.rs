//! The file formats: audio2rig-anim, -publish, -keys, the settings sidecar; NPY, Live Link CSV, Maya .anim.
