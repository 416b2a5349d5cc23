"""Video in: decoding and validating recordings, frame-rate reduction, keyframes, clips on disk (Sec. 3.1)."""
