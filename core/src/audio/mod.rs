//! Audio: WAV decoding, resampling to 16 kHz mono, log-mel features.
