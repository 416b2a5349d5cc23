"""Hands and hand-object interaction detection: the pretrained hand models and the HOI backends (Sec. 3.4.1)."""
