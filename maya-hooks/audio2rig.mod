+ audio2rig 0.1.0 .
