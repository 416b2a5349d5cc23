"""The interacted object: proposals, Object Selection and naming (the IOUM, Sec. 3.4.1)."""
